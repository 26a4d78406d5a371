"""The product's lowest floor: what every package of continuum-payload (``arm``,
``estimation``, ``mavlink_bridge``, ``payload_app``) may import, and which imports none of
them: :mod:`continuum_payload.errors`, the one exception tree, and
:mod:`continuum_payload.schema`, how a config section and its keys' ranges are declared and
parsed; :mod:`continuum_payload.bytecode`, where the project's own modules keep their
bytecode when Python keeps none beside them; :mod:`continuum_payload.waiting`, the one
polling wait (a loop over a duration, a predicate until it holds)."""
