"""One voice: reconcile() believes the most direct decided finding and says why."""

from __future__ import annotations

import pytest

from tomorecon.theory.evidence import BLIND, EVIDENCE, WHY, Finding, reconcile


def _names(kind: str, text: str) -> bool:
    """Whether ``text`` names the evidence ``kind`` ("Monte-Carlo" counts as Monte Carlo)."""
    return kind.lower() in text.lower().replace("-", " ")


def test_ground_truth_believed_over_monte_carlo_when_they_disagree():
    mc = Finding("Monte Carlo", "unique up to 700 particles", True)
    gt = Finding("ground truth", "Q = 0.6, many ghosts", False)
    r = reconcile([mc, gt])  # order given does not matter
    assert r.believed is gt
    assert not r.agree
    assert [f.evidence for f in r.findings] == ["ground truth", "Monte Carlo"]
    assert "believe the ground truth" in r.summary
    assert _names("Monte Carlo", r.summary.split("believe")[0])  # the overruled, named
    assert "unique up to 700 particles" in r.summary  # with what it said
    assert WHY["ground truth"] in r.summary and BLIND["Monte Carlo"] in r.summary
    assert r.summary.startswith("Q = 0.6, many ghosts (")  # the believed claim first


@pytest.mark.parametrize("kinds", [
    ("guarantee", "Monte Carlo", "measured simulation", "certificate", "ground truth"),
    ("guarantee", "measured simulation"),
    ("Monte Carlo", "certificate"),
])
def test_most_direct_decided_is_believed(kinds):
    fs = [Finding(k, f"claim of {k}", i % 2 == 0) for i, k in enumerate(kinds)]
    r = reconcile(fs)
    best = min(kinds, key=EVIDENCE.index)
    assert r.believed.evidence == best


def test_agreement_lists_the_others():
    fs = [Finding("guarantee", "g", True), Finding("measured simulation", "m", True),
          Finding("Monte Carlo", "mc", True)]
    r = reconcile(fs)
    assert r.agree and r.believed.evidence == "measured simulation"
    assert r.summary.startswith("m (")
    assert "Monte Carlo and guarantee agree" in r.summary
    assert "believe" not in r.summary
    one = reconcile(fs[:2])
    assert "guarantee agrees" in one.summary and one.agree
    alone = reconcile(fs[1:2])
    assert "agree" not in alone.summary and _names("measured simulation", alone.summary)


def test_undecided_never_believed():
    fs = [Finding("ground truth", "cannot tell", None), Finding("guarantee", "bound holds", False)]
    r = reconcile(fs)
    assert r.believed.evidence == "guarantee"
    assert r.agree  # the undecided one does not disagree
    none = reconcile([Finding("ground truth", "?", None), Finding("certificate", "??", None)])
    assert none.believed is None
    assert none.summary.startswith("no evidence decides this seeding")
    assert "ground truth: ?" in none.summary
    assert reconcile([]).believed is None
    assert none.to_dict()["believed"] is None


def test_against_lists_every_disagreeing_finding():
    fs = [Finding("certificate", "unique", True), Finding("Monte Carlo", "not unique", False),
          Finding("guarantee", "not guaranteed", False), Finding("measured simulation", "ok",
                                                                  True)]
    r = reconcile(fs)
    assert r.believed.evidence == "certificate" and not r.agree
    head, _, tail = r.summary.partition("believe the certificate")
    assert tail, r.summary
    assert _names("Monte Carlo", head) and _names("guarantee", head)
    assert "not unique" in head and "not guaranteed" in head
    assert BLIND["Monte Carlo"] in tail and BLIND["guarantee"] in tail
    assert BLIND["measured simulation"] not in r.summary  # it agrees: not overruled
    assert r.to_dict()["believed"] == "certificate"


def test_unknown_evidence_kind_raises():
    with pytest.raises(ValueError, match="evidence must be one of"):
        Finding("hunch", "trust me", True)
