"""Behaviour kept through refactorings: the arrays of a simulate output, a small campaign
store and a diagnose JSON hash to the values recorded before the package layout moved
(``tests/reference/behaviour_hashes.py`` made them; a deliberate change that moves them
rewrites ``behaviour_hashes.json`` and says why in its commit)."""

import json
from pathlib import Path

import pytest

from stickslip.solver import kernel
from tests.reference.behaviour_hashes import compute, instruction_set

RECORDED = Path(__file__).parent / "reference" / "behaviour_hashes.json"


@pytest.mark.slow
@pytest.mark.skipif(kernel.resolve() != "c", reason="recorded with the C kernel (the NumPy "
                    "kernel's bits are checked against it in test_kernel.py)")
def test_simulate_campaign_and_diagnose_are_bit_identical_to_the_recorded_hashes():
    by_set = json.loads(RECORDED.read_text())
    here = instruction_set()
    if here not in by_set:
        pytest.skip(f"no hashes recorded for this instruction set ({here!r}; recorded: "
                    f"{', '.join(sorted(by_set))}): the C kernel's bits depend on it; record them "
                    "with `python -m tests.reference.behaviour_hashes tests/reference/behaviour_hashes.json`"
                    " on the commit before a change")
    recorded = by_set[here]
    now = compute()
    for part in ("simulate", "campaign"):
        changed = sorted(k for k in recorded[part] if recorded[part][k] != now[part].get(k))
        assert not changed, f"{part}: arrays changed: {changed}"
        assert set(now[part]) == set(recorded[part])
    if "diagnose" not in recorded:  # dropped where a change moved it and this set was not at hand
        pytest.skip(f"simulate and campaign match; no diagnose hash recorded for {here!r}")
    assert now["diagnose_payload"] == recorded["diagnose_payload"]
    assert now["diagnose"] == recorded["diagnose"]
