"""Benchmark of the analysis commands on the report's full zero-wind sweep (4 × 25 s, 5 kS/s FSM + telemetry).

    python bench/analysis.py [--recording RUN.mcap] [--keep DIR]

Without ``--recording`` the sweep is recorded first with ``rig demo --full`` (runner + simulated drives +
simulated DAQ, virtual clock). Prints the wall and CPU time of ``rig analyze`` (target ≤ 10 s), split into
loading and the load computation, and of writing the plots. The ``rig trace`` half is added by its module's
owner below the ``analyze`` section.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path


def record_sweep(out: Path) -> Path:
    from typer.testing import CliRunner

    from rig.cli import app

    t = time.perf_counter()
    res = CliRunner().invoke(app, ["demo", "--full", "--out", str(out), "--json"])
    if res.exit_code != 0:
        sys.exit(f"rig demo --full failed: {res.output[-2000:]}")
    path = sorted(out.rglob("*.mcap"))[0]
    print(f"recorded {path} ({path.stat().st_size / 1e6:.1f} MB) in {time.perf_counter() - t:.1f} s")
    return path


def bench_analyze(path: Path, out_dir: Path) -> dict:
    from rig.analysis.loads import analyze_run
    from rig.analysis.plots import write_plots
    from rig.analysis.report import run_json
    from rig.analysis.run_data import load_run

    t0, c0 = time.perf_counter(), time.process_time()
    run = load_run(path, require_fsm=True)
    t_load = time.perf_counter() - t0
    n_fsm = run.wrench[1].shape[1]
    t1, c1 = time.perf_counter(), time.process_time()
    res = analyze_run(path)
    wall, cpu = time.perf_counter() - t1, time.process_time() - c1
    doc = run_json(res)
    t2 = time.perf_counter()
    files = write_plots(res, out_dir)
    t_plots = time.perf_counter() - t2
    fig = {"fsm_samples": n_fsm, "steps": len(res.steps), "load_s": round(t_load, 2),
           "analyze_wall_s": round(wall, 2), "analyze_cpu_s": round(cpu, 2), "plots_s": round(t_plots, 2),
           "n_plots": len(files), "target_s": 10.0, "ok": wall <= 10.0}
    print(f"rig analyze: {len(res.steps)} steps, {n_fsm} FSM samples: {wall:.2f} s wall ({cpu:.2f} s CPU; "
          f"of it loading {t_load:.2f} s), plots {t_plots:.2f} s for {len(files)} PNGs; target <= 10 s: "
          f"{'met' if wall <= 10 else 'MISSED'}")
    for s in doc["steps"]:
        a, c = s["aero_wing_mean"], s["aero_wing_ci95"]
        print(f"  step {s['index']:2d} f {s['f_hz']:g} Hz phs {s['phs_deg']:4g}°  cycles {s['n_cycles']:3d}  "
              f"aero@wing Fx {a['fx']:+.4f}±{c['fx'] or 0:.4f} N  Fy {a['fy']:+.4f}±{c['fy'] or 0:.4f} N  "
              f"Mz {a['mz']:+.5f}±{c['mz'] or 0:.5f} N·m  phase err max {s['phase_error_deg']['max']:.3f}°")
    return fig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", type=Path, help="an existing full-sweep recording")
    ap.add_argument("--keep", type=Path, help="keep the recording and plots in this folder")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        path = args.recording or record_sweep(base)
        plots = base / "analysis"
        plots.mkdir(exist_ok=True)
        fig = bench_analyze(path, plots)
        print(json.dumps({"analyze": fig}))


if __name__ == "__main__":
    main()
