"""One voice: every verdict names its evidence, and disagreements say which to believe.

tomorecon answers "is this seeding recoverable?" from up to five kinds of
evidence, which can disagree because they answer different questions:

* **ground truth**: this reconstruction compared with the particles that made
  its images (synthetic data only);
* **certificate**: a proof, for this very instance, that its exact-data
  reduced system has one nonnegative solution (or that it has several);
* **measured simulation**: the user's rig, volume, imaging and method
  simulated at this seeding, many independent seedings, scored against their
  ground truth (``advise --case``, ``advise --measure``);
* **Monte Carlo**: where random seedings of the rig's weight matrix make the
  expected reduced system stop being overdetermined (exact, noise-free data);
* **guarantee**: the paper's bounds on that expected size (Propositions 3.6,
  3.7), which hold with high probability and are conservative.

They are listed from the most to the least direct. When two disagree the more
direct one is to be believed, and :func:`reconcile` says so and why.

Q, wherever tomorecon prints it, is the reconstruction quality of Elsinga et
al. (2006): the normalised correlation ``<E, E*> / (|E| |E*|)`` of the
reconstructed volume ``E`` with the true volume ``E*``; 1 is perfect, and
0.75 is the usual acceptance level.

References
----------
.. [1] G. E. Elsinga, F. Scarano, B. Wieneke, B. W. van Oudheusden,
   "Tomographic particle image velocimetry", Exp. Fluids 41, 933-947 (2006),
   doi:10.1007/s00348-006-0212-z
.. [2] S. Petra, C. Schnörr, A. Schröder, "Critical parameter values and
   reconstruction properties of discrete tomography: application to
   experimental fluid dynamics", Fundam. Inform. 125, 285-312 (2013),
   doi:10.3233/FI-2013-865
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

#: The kinds of evidence, most direct first.
EVIDENCE = ("ground truth", "certificate", "measured simulation", "Monte Carlo", "guarantee")

#: Why each kind is to be believed over the ones after it.
WHY = {
    "ground truth": "it compares this very reconstruction with the particles that made its "
                    "images",
    "certificate": "it proves uniqueness, or its absence, for this very instance's "
                   "exact-data system",
    "measured simulation": "it reconstructs this rig's images, with their noise, blur, zero "
                           "threshold and method, and scores them against the truth",
    "Monte Carlo": "it estimates where the rig's expected reduced system stops being "
                   "overdetermined, from random seedings of its weight matrix",
    "guarantee": "it bounds the expected reduced system (Propositions 3.6, 3.7) and holds "
                 "with high probability",
}

#: What each kind does not see, said when it is overruled.
BLIND = {
    "certificate": "speaks of exact data, not of noise or where the solver stopped",
    "measured simulation": "is a statistic over random seedings, not this one",
    "Monte Carlo": "assume exact, noise-free data and say nothing of noise, discretisation "
                   "or the solver",
    "guarantee": "is a conservative bound on an expectation",
}
#: How a sentence names each kind.
NOUN = {"ground truth": "the ground truth", "certificate": "the certificate",
        "measured simulation": "the measured simulation",
        "Monte Carlo": "the Monte-Carlo thresholds", "guarantee": "the guarantee"}

#: One line defining Q, for every table and report that prints it.
Q_DEFINITION = ("Q = <E, E*> / (|E| |E*|), the correlation of the reconstructed volume E "
                "with the true volume E* (Elsinga et al. 2006): 1 is perfect, 0.75 the "
                "usual acceptance level")


@dataclass(frozen=True)
class Finding:
    """What one kind of evidence says: its claim, and whether it is favourable.

    ``favourable`` is True when the evidence says the seeding is recovered
    (unique, or meeting the requirements), False when not, None when it
    cannot tell.
    """

    evidence: str
    claim: str
    favourable: bool | None

    def __post_init__(self) -> None:
        if self.evidence not in EVIDENCE:
            raise ValueError(f"evidence must be one of {', '.join(EVIDENCE)}, got "
                             f"{self.evidence!r}")

    def to_dict(self) -> dict:
        return {"evidence": self.evidence, "claim": self.claim, "favourable": self.favourable}


@dataclass(frozen=True)
class Reconciled:
    """The findings, the one to believe, and a sentence saying why when they disagree."""

    findings: tuple[Finding, ...]
    believed: Finding | None
    agree: bool
    summary: str

    def to_dict(self) -> dict:
        return {"findings": [f.to_dict() for f in self.findings],
                "believed": None if self.believed is None else self.believed.evidence,
                "agree": self.agree, "summary": self.summary}


def reconcile(findings: Sequence[Finding]) -> Reconciled:
    """The most direct decided finding, and how the others relate to it.

    Findings that cannot tell (``favourable`` None) are listed but never
    believed over one that can.
    """
    fs = tuple(sorted(findings, key=lambda f: EVIDENCE.index(f.evidence)))
    decided = [f for f in fs if f.favourable is not None]
    if not decided:
        return Reconciled(fs, None, True, "no evidence decides this seeding" + (
            f" ({'; '.join(f'{f.evidence}: {f.claim}' for f in fs)})" if fs else ""))
    top = decided[0]
    against = [f for f in decided[1:] if f.favourable != top.favourable]
    along = [f.evidence for f in decided[1:] if f.favourable == top.favourable]
    text = f"{top.claim} ({top.evidence}"
    text += f"; {_join(along)} agree{'s' if len(along) == 1 else ''})" if along else ")"
    if not against:
        return Reconciled(fs, top, True, text)
    parts = "; ".join(f"{NOUN[f.evidence]} say{'' if f.evidence == 'Monte Carlo' else 's'} "
                      f"{f.claim}" for f in against)
    blind = "; ".join(f"{NOUN[f.evidence].removeprefix('the ')} {BLIND[f.evidence]}"
                      for f in against)
    text += (f". {parts[0].upper()}{parts[1:]}: believe {NOUN[top.evidence]}, because "
             f"{WHY[top.evidence]}, while the {blind}")
    return Reconciled(fs, top, False, text)


def _join(items: Sequence[str]) -> str:
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


#: A short definition of Q for table cells.
Q_SHORT = "correlation with the true volume; 1 is perfect, 0.75 acceptable"
#: What ground truth must show for a camera reconstruction to count as recovered (the
#: default requirement of ``advise --case``).
GOOD_Q, GOOD_GHOSTS = 0.75, 0.2


def ground_truth_finding(quality: float, n_ghosts: int, n_missed: int,
                         n_particles: int) -> Finding:
    """A camera reconstruction against its truth: good when Q >= 0.75, ghosts <= 0.2 each."""
    n = max(int(n_particles), 1)
    g, m = n_ghosts / n, n_missed / n
    ok = quality >= GOOD_Q and g <= GOOD_GHOSTS
    return Finding("ground truth",
                   f"Q {quality:.3f}, {g:.2f} ghosts and {m:.2f} missed per particle, which "
                   f"{'meets' if ok else 'misses'} Q>={GOOD_Q:g}, ghosts<={GOOD_GHOSTS:g}", ok)


def exact_finding(exact: bool, max_error: float) -> Finding:
    """A lattice reconstruction against its truth: exact recovery or not."""
    return Finding("ground truth",
                   "the particles were recovered exactly" if exact else
                   f"the particles were not recovered exactly (max |x - x_true| = "
                   f"{max_error:.3g})", bool(exact))


def threshold_finding(verdict) -> Finding:
    """A :class:`~tomorecon.theory.verdicts.SeedingVerdict`: Monte Carlo or a guarantee."""
    from tomorecon.theory.critical import THRESHOLD_LABELS
    from tomorecon.theory.verdicts import UNIQUE

    kind = "Monte Carlo" if verdict.method == "mc" else "guarantee"
    label = THRESHOLD_LABELS[verdict.criterion]
    limit = "no limit" if verdict.safe_k is None else f"{verdict.safe_k:.0f} particles"
    return Finding(kind, f"{verdict.prediction} ({verdict.k:g} particles against {label} = "
                         f"{limit})", verdict.prediction == UNIQUE)


def certificate_finding(verdict) -> Finding:
    """A uniqueness certificate (:func:`tomorecon.solvers.certify_unique`)."""
    text = {True: "the exact-data system has this one nonnegative solution",
            False: "the exact-data system has other nonnegative solutions (ghosts)",
            None: "undecided"}[verdict.unique]
    return Finding("certificate", text, verdict.unique)
