"""Ablations of the encoder (the paper's Tables 2-3): one short `vnps train` run per switched-off part.

Every run starts from the same seed, data and steps as the full model (the shipped configuration:
orientation stem, 3 x 3 layout grid, 4 Mamba blocks); the table gives the held-out validation figures
at the best checkpoint and each run's recall@1 as a ratio of the full model's. Runs go to
``--out/<variant>`` and are reused when their ``history.json`` already holds ``--steps`` steps.
Short runs are noisy (300 held-out frames: one standard error of recall@1 is about 0.027).
Usage: python scripts/ablations.py [--steps 300] [--batch 16] [--parallel 2] [--variants full no_ssm_state ...]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from app.config import REPO_DIR

NAIP = REPO_DIR / "data" / "naip"
TRAIN_DATES = ("20090818", "20100629", "20140720", "20150926", "20160816", "20170827", "20180716", "20190904")
BASE_FLAGS = ["--orientation-stem", "--spatial-grid", "3"]
VARIANTS: dict[str, tuple[str, list[str]]] = {
    "full": ("all parts (the shipped configuration)", []),
    "no_gaussian_pyramid": ("Table 2: no Gaussian pyramid", ["--no-gaussian-pyramid"]),
    "no_residual_network": ("Table 2: no residual skips", ["--no-residual-network"]),
    "no_cross_scale_fusion": ("Table 2: no cross-scale fusion", ["--no-cross-scale-fusion"]),
    "mamba_1": ("Table 3: 1 Mamba block", ["--mamba-blocks", "1"]),
    "mamba_2": ("Table 3: 2 Mamba blocks", ["--mamba-blocks", "2"]),
    "no_ssm_state": ("Table 3: no long-sequence memory", ["--no-ssm-state"]),
    "no_adaptive_weighting": ("Table 3: no adaptive weighting", ["--no-adaptive-weighting"]),
    "no_global_context": ("Table 3: no global context", ["--no-global-context"]),
}


def command(variant: str, out: Path, steps: int, batch: int, seed: int) -> list[str]:
    """The `vnps train` command line of one variant."""
    maps = [str(next(NAIP.glob(f"*_{d}.tif"))) for d in TRAIN_DATES]
    return [sys.executable, "-m", "app.cli", "train", *maps, "--out", str(out / variant), "--steps", str(steps),
            "--batch", str(batch), "--seed", str(seed), "--checkpoint-every", str(max(1, steps // 3)),
            *BASE_FLAGS, *VARIANTS[variant][1]]


def finished(run: Path, steps: int) -> bool:
    """True when the run's history already reaches ``steps``."""
    path = run / "history.json"
    if not path.exists():
        return False
    history = json.loads(path.read_text())
    return bool(history["validation"]) and history["validation"][-1]["step"] >= steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--parallel", type=int, default=2, help="runs at once (each uses one torch thread)")
    parser.add_argument("--out", type=Path, default=REPO_DIR / "runs" / "ablations")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    args = parser.parse_args()
    todo = [v for v in args.variants if not finished(args.out / v, args.steps)]
    running: list[tuple[str, subprocess.Popen[bytes], float]] = []
    elapsed: dict[str, float] = {}
    args.out.mkdir(parents=True, exist_ok=True)
    while todo or running:
        while todo and len(running) < args.parallel:
            variant = todo.pop(0)
            log = (args.out / f"{variant}.log").open("wb")
            cmd = command(variant, args.out, args.steps, args.batch, args.seed)
            running.append((variant, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=REPO_DIR),
                            time.perf_counter()))
            print(f"started {variant}", flush=True)
        for item in list(running):
            variant, proc, t0 = item
            if proc.poll() is not None:
                running.remove(item)
                elapsed[variant] = time.perf_counter() - t0
                print(f"finished {variant} (exit {proc.returncode}, {elapsed[variant]:.0f} s)", flush=True)
        time.sleep(2.0)
    rows = {}
    for variant in args.variants:
        path = args.out / variant / "history.json"
        if not path.exists():
            continue
        history = json.loads(path.read_text())
        best = max(history["validation"], key=lambda m: (m["recall_at_1"], -m["median_error_m"]))
        rows[variant] = (best, history["untrained"])
    full = rows.get("full", (None, None))[0]
    print(f"\n{args.steps} steps x batch {args.batch}, seed {args.seed}; best checkpoint of each run")
    print(f"{'variant':24s} {'what':40s} {'R@1':>6s} {'R@5':>6s} {'med m':>7s} {'step':>5s} {'R@1 / full':>10s}")
    for variant, (best, _) in rows.items():
        ratio = best["recall_at_1"] / full["recall_at_1"] if full and full["recall_at_1"] else float("nan")
        print(f"{variant:24s} {VARIANTS[variant][0]:40s} {best['recall_at_1']:6.3f} {best['recall_at_5']:6.3f} "
              f"{best['median_error_m']:7.0f} {best['step']:5d} {ratio:10.2f}")
    if full:
        untrained = rows["full"][1]
        print(f"{'(untrained full)':24s} {'':40s} {untrained['recall_at_1']:6.3f} {untrained['recall_at_5']:6.3f}")


if __name__ == "__main__":
    main()
