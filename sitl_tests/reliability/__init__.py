"""The reliability and security campaign (issue 7).

The campaign functions live in the modules of this package and return plain result records;
the ``test_*.py`` modules run them in a bounded form and assert the invariants (0 crashes,
0 unintended motions, 0 corruptions, 0 attacks accepted, safe state reached);
``benchmarks/reliability.py`` runs them in the report form (``--long`` for the long one) and
writes ``docs/reliability.md``.
"""
