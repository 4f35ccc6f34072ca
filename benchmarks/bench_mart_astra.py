"""MART and SMART sweep throughput, side by side with ASTRA's CPU SIRT on the same matrix.

Throughput is nonzeros processed per second, ``nnz(A) * sweeps / seconds``,
where one sweep (one SIRT iteration for ASTRA) is one forward and one back
projection over the whole matrix. Everything runs on the FULL cube4 matrix
(``reduce=False``; MART in the four camera blocks, ``blocks=g.ray_camera``)
at d = 30 and d = 55 (the one the targets are for), with consistent data
b = A x from 0.5 d^2 binary particles.

* tomorecon: ``solve(A, b, "mart" | "smart", reduce=False, n_sweeps=S,
  dtype=..., threads=...)``, i.e. the compiled kernels of
  ``tomorecon.core.sparse_kernels`` (MART: one fused pass per camera block,
  ``mart_disjoint_step``; SMART: ``forward_log_ratio`` then
  ``multiplicative_update``). Its setup (splitting A into blocks, int32
  copies, the transpose, the initial volume, the final residual) happens
  inside ``solve``, so the sweep time is taken as the difference
  ``t(S = 101) - t(S = 1)``, i.e. 100 sweeps, and the setup as ``t(S = 1)``
  minus one sweep. float32 (ASTRA's precision) and float64 (the default), on
  every core (``threads=None``, two on the reference machine) and on one
  (``threads=1``).
* ASTRA toolbox 2.x, CPU: the ``sparse_matrix`` projector on exactly A (as
  float32, which ASTRA requires), algorithm ``SIRT``; it runs on one core.
  Setup is creating the matrix, projector, data and algorithm objects.
  ``astra.algorithm.run`` also recomputes the row and column sums on every
  call, so its 100 iterations are likewise ``t(run 101) - t(run 1)``; a plain
  ``run(100)`` is printed too.

Each timing is the best of ``REPEAT`` rounds; every round times every
configuration once, one after the other, so that a burst of other work on a
shared machine hits all of them alike rather than one. Targets (d = 55, every core): float32 at
least 1.5x ASTRA's throughput, float64 at least 1.2x. If ASTRA is missing or
fails, that is said and MART and SMART are still timed. The load average is
printed first: on a shared machine a busy core slows the two-thread runs most.

Run: python benchmarks/bench_mart_astra.py
     (ASTRA: pip install -r benchmarks/requirements.txt)
"""

from __future__ import annotations

import os
import time

import numpy as np
import scipy.sparse as sp

from tomorecon.core.threads import available_cores
from tomorecon.geometry import cube4
from tomorecon.pipeline import make_lattice_instance
from tomorecon.solvers import solve

SIZES = (30, 55)
SWEEPS = 100
REPEAT = 7
SEED = 0
#: Throughput targets against ASTRA, per dtype, at d = 55 on every core.
TARGETS = {"float32": 1.5, "float64": 1.2}


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


class Tomorecon:
    """``solve`` with one method, dtype and thread count; ``run(S)`` runs S sweeps."""

    def __init__(self, method: str, A, b, blocks, dtype: str, threads: int | None):
        self.A, self.b, self.method, self.dtype, self.threads = A, b, method, dtype, threads
        self.kw = {"blocks": blocks} if method == "mart" else {}
        self.setup_extra = 0.0

    def run(self, sweeps: int):
        return solve(self.A, self.b, self.method, reduce=False, n_sweeps=sweeps,
                     dtype=self.dtype, threads=self.threads, **self.kw)

    def rel_res(self) -> float:
        return self.run(SWEEPS).residual_norm / float(np.linalg.norm(self.b))

    def close(self) -> None:
        pass


class Astra:
    """ASTRA's CPU SIRT on exactly A; ``run(S)`` runs S iterations from zero."""

    def __init__(self, astra, A, b):
        self.astra, self.A, self.b = astra, A, b
        m, n = A.shape
        self.ids: dict = {}
        t0 = time.perf_counter()
        try:
            ids = self.ids
            ids["matrix"] = astra.matrix.create(sp.csr_matrix(A, dtype=np.float32))
            proj_geom = astra.create_proj_geom("sparse_matrix", 1.0, m, np.zeros(1),
                                               ids["matrix"])
            vol_geom = astra.create_vol_geom(1, n)
            ids["projector"] = astra.create_projector("sparse_matrix", proj_geom, vol_geom)
            ids["sino"] = astra.data2d.create("-sino", proj_geom,
                                              b.reshape(1, m).astype(np.float32))
            ids["vol"] = astra.data2d.create("-vol", vol_geom, 0.0)
            cfg = astra.astra_dict("SIRT")
            cfg["ProjectorId"] = ids["projector"]
            cfg["ProjectionDataId"] = ids["sino"]
            cfg["ReconstructionDataId"] = ids["vol"]
            ids["alg"] = astra.algorithm.create(cfg)
        except Exception:
            self.close()
            raise
        self.setup_extra = time.perf_counter() - t0

    def run(self, iters: int) -> None:
        self.astra.data2d.store(self.ids["vol"], 0.0)  # restart from zero each time
        self.astra.algorithm.run(self.ids["alg"], iters)

    def rel_res(self) -> float:
        self.run(SWEEPS)
        x = self.astra.data2d.get(self.ids["vol"]).ravel().astype(np.float64)
        return float(np.linalg.norm(self.A @ x - self.b) / np.linalg.norm(self.b))

    def close(self) -> None:
        astra, ids = self.astra, self.ids
        if "alg" in ids:
            astra.algorithm.delete(ids["alg"])
        astra.data2d.delete([ids[k] for k in ("sino", "vol") if k in ids])
        if "projector" in ids:
            astra.projector.delete(ids["projector"])
        if "matrix" in ids:
            astra.matrix.delete(ids["matrix"])
        ids.clear()


def measure(runners: dict) -> dict:
    """Best-of-REPEAT sweep and setup times of every runner, in interleaved rounds."""
    best = {k: {"t1": np.inf, "many": np.inf, "plain": np.inf} for k in runners}
    for r in runners.values():
        r.run(1)  # warm-up: compiled code loaded, caches filled
    for _ in range(REPEAT):
        for label, r in runners.items():
            b = best[label]
            b["t1"] = min(b["t1"], timed(lambda r=r: r.run(1)))
            b["many"] = min(b["many"], timed(lambda r=r: r.run(SWEEPS + 1)))
            if isinstance(r, Astra):
                b["plain"] = min(b["plain"], timed(lambda r=r: r.run(SWEEPS)))
    out = {}
    for label, r in runners.items():
        b = best[label]
        sweeps = max(b["many"] - b["t1"], 1e-12)
        out[label] = {"sweeps": sweeps,
                      "setup": r.setup_extra + max(b["t1"] - sweeps / SWEEPS, 0.0),
                      "rel_res": r.rel_res()}
        if np.isfinite(b["plain"]):
            out[label]["plain"] = b["plain"]
    return out


def main() -> None:
    try:
        import astra

        astra_note = f"ASTRA toolbox {astra.__version__}, CPU (CUDA in use: {astra.use_cuda()})"
    except Exception as exc:  # ImportError, or a broken binary wheel
        astra = None
        astra_note = (f"ASTRA toolbox NOT AVAILABLE ({type(exc).__name__}: {exc}); "
                      f"timing MART and SMART only")
    cores = available_cores()
    print(astra_note)
    print(f"throughput = nnz(A) * {SWEEPS} sweeps / seconds for {SWEEPS} sweeps "
          f"(best of {REPEAT} interleaved rounds), full cube4 matrix; {cores} cores, "
          f"load average {os.getloadavg()[0]:.2f}")
    thread_counts = (None, 1) if cores > 1 else (None,)
    astra_label = "ASTRA SIRT float32, 1 core"
    for d in SIZES:
        g = cube4(d)
        A = g.A
        inst = make_lattice_instance(g, int(0.5 * d * d), np.random.default_rng(SEED))
        b = inst.b
        print(f"cube4 d={d}: {A.shape[0]} x {A.shape[1]}, nnz {A.nnz:,}, "
              f"{inst.n_particles} particles")
        runners: dict = {}
        if astra is not None:
            try:
                runners[astra_label] = Astra(astra, A, b)
            except Exception as exc:
                print(f"  ASTRA SIRT FAILED: {type(exc).__name__}: {exc}")
        for threads in thread_counts:
            where = f"{cores} threads" if threads is None else f"{threads} thread"
            for dtype in ("float32", "float64"):
                for method, blocks in (("mart", g.ray_camera), ("smart", None)):
                    runners[f"{method.upper():<5} {dtype}, {where}"] = Tomorecon(
                        method, A, b, blocks, dtype, threads)
        try:
            rows = measure(runners)
        except Exception as exc:
            if astra_label not in runners:
                raise
            print(f"  ASTRA SIRT FAILED: {type(exc).__name__}: {exc}")
            runners.pop(astra_label).close()
            rows = measure(runners)
        finally:
            for r in runners.values():
                r.close()
        thr_astra = A.nnz * SWEEPS / rows[astra_label]["sweeps"] if astra_label in rows else None
        for label, r in rows.items():
            thr = A.nnz * SWEEPS / r["sweeps"]
            ratio = f"{thr / thr_astra:5.2f}x ASTRA" if thr_astra else " " * 11
            extra = f"   plain run({SWEEPS}) {r['plain']:.3f} s" if "plain" in r else ""
            print(f"  {label:<28} {SWEEPS} sweeps {r['sweeps']:7.3f} s  "
                  f"{thr / 1e6:7.1f} M nnz/s  {ratio}   setup {r['setup'] * 1e3:7.1f} ms   "
                  f"rel. residual {r['rel_res']:.1e}{extra}")
        if thr_astra is not None and d == max(SIZES):
            for label, runner in runners.items():
                if not isinstance(runner, Tomorecon) or runner.threads is not None:
                    continue
                r = rows[label]
                ratio = A.nnz * SWEEPS / r["sweeps"] / thr_astra
                plain = rows[astra_label]["plain"] / r["sweeps"]
                target = TARGETS[runner.dtype]
                print(f"  target {label:<28} {ratio:5.2f}x >= {target}x: "
                      f"{'met' if ratio >= target else 'MISSED'}  "
                      f"(against ASTRA's plain run({SWEEPS}): {plain:5.2f}x)")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
