"""No dead code in the product (issue 18): vulture over arm/, estimation/, mavlink_bridge/,
payload_app/ and continuum_payload/ (the generated MAVLink dialect left out).

vulture rates an unused function, method, class or property at 60 % confidence (it cannot see
calls made by name at run time); unused imports, arguments and unreachable code at 90–100 %.
Both checks below read the tests, the SITL tests, the benchmarks and their support package
(``testsupport``) as users of the product, so a helper that only they call counts as used;
names only a library calls are in ``tests/dead_code_whitelist.py``, each with its reason.
"""

from __future__ import annotations

from pathlib import Path

import vulture

REPO = Path(__file__).resolve().parents[1]
PRODUCT = ("arm", "estimation", "mavlink_bridge", "payload_app", "continuum_payload")
USERS = ("tests", "sitl_tests", "benchmarks", "testsupport")
EXCLUDE = ["mavlink_bridge/generated"]
CODE_KINDS = {"function", "method", "class", "property"}


def unused(paths: tuple[str, ...], min_confidence: int) -> list[vulture.core.Item]:
    v = vulture.Vulture(verbose=False)
    v.scavenge([str(REPO / p) for p in paths], exclude=EXCLUDE)
    product = tuple(str(REPO / p) + "/" for p in PRODUCT)
    return [item for item in v.get_unused_code(min_confidence=min_confidence)
            if str(item.filename).startswith(product)]


def report(items: list[vulture.core.Item]) -> str:
    return "\n".join(str(i.get_report()).replace(str(REPO) + "/", "") for i in items)


def test_every_function_class_and_method_of_the_product_is_used() -> None:
    dead = [i for i in unused(PRODUCT + USERS, 60) if i.typ in CODE_KINDS]
    assert not dead, ("unused code (delete it, or if a library calls it, add it to "
                      "tests/dead_code_whitelist.py saying which):\n" + report(dead))


def test_the_product_has_no_unused_import_or_argument_or_unreachable_code() -> None:
    dead = unused(PRODUCT, 80)
    assert not dead, "dead code:\n" + report(dead)
