"""How densely may I seed? A measured ladder on a rig, and the depth-profile check.

The case is ``data_synth/benchmark4_slab.toml``: benchmark4's four cameras
looking at a volume twice as deep as its light sheet. The script

1. measures the rig's seeding curve (what ``tomorecon advise --case`` does):
   a ladder of seeding densities, three independent seedings each, every one
   rendered, reconstructed with SMART and scored against its truth; the answer
   is the largest ppp whose quality Q, ghosts and missed particles meet the
   requirements, with its interval;
2. reconstructs the sparsest and the densest seeding once more and draws their
   depth profiles: the intensity outside the lit slab, which an experiment can
   see without ground truth, rises with the seeding as the ghosts do.

Writes ``ladder.png`` and ``depth_profiles.png`` into OUT_DIR (default
``seeding-advice``). Set TOMORECON_EXAMPLE_SMOKE=1 for a quicker run.

Run: python examples/seeding_advice.py [OUT_DIR]
"""

from __future__ import annotations

import os
import sys
from dataclasses import replace
from pathlib import Path

from tomorecon.io.cases import load_case
from tomorecon.pipeline.case import reconstruct_case
from tomorecon.pipeline.seeding_ladder import (
    DEFAULT_REQUIRE,
    LadderSpec,
    MemoryLadderStore,
    describe_answer,
    parse_requirements,
    run_ladder,
)
from tomorecon.viz.advice_figures import plot_seeding_ladder
from tomorecon.viz.figures import plot_depth_profiles

ROOT = Path(__file__).resolve().parents[1]


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    smoke = os.environ.get("TOMORECON_EXAMPLE_SMOKE") == "1"
    case = load_case(ROOT / "data_synth" / "benchmark4_slab.toml")
    # ppp counts every particle seeded; half of them are in the light sheet
    ladder = (0.02, 0.08) if smoke else (0.0125, 0.025, 0.05, 0.1, 0.2)
    spec = LadderSpec(case, "smart", trials=2 if smoke else 3, seed=case.seed)
    store = MemoryLadderStore()
    result = run_ladder(spec, ladder, parse_requirements(DEFAULT_REQUIRE), store,
                        refine=0 if smoke else 2, n_workers=0, thresholds=not smoke)
    plot_seeding_ladder(result, store.rows(), out / "ladder.png")
    print(describe_answer(result))
    profiles = {}
    for ppp in (ladder[0], ladder[-1]):
        c = replace(case, seeding=replace(case.seeding, ppp=ppp, count=None))
        rec = reconstruct_case(c, thresholds=False)
        profiles[f"{ppp:g} ppp"] = rec.depth()
        print(f"{ppp:g} ppp: Q {rec.quality:.3f}, slab SNR {rec.depth()['snr']['snr']:.3g}")
    plot_depth_profiles(profiles, out / "depth_profiles.png",
                        title=f"{case.name}: the ghost level outside the light sheet")
    print(f"figures: {out / 'ladder.png'}, {out / 'depth_profiles.png'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("seeding-advice"))
