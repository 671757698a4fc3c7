"""`vnps train` and `vnps export`: the CLI of the training package."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from app.nn.config import ModelConfig

DEFAULT_MODEL_DIR = Path(__file__).resolve().parent.parent / "assets" / "models"

TRAIN_HELP = """Self-supervised dynamic-triplet training of the baseline and real-time encoders.

The 2012-07-31 and 2020-08-31 NAIP dates are skipped (acceptance test); the eastern
--val-fraction of the scene is held out and used for the validation figures at each checkpoint.

example:
  vnps train data/naip/*.tif --out runs/default --steps 1200 --batch 20 --orientation-stem --spatial-grid 3
  vnps train data/naip/*.tif --out runs/default --steps 1500 --resume runs/default/last.pt
"""

EXPORT_HELP = """Export a checkpoint to baseline.onnx + realtime.onnx + manifest.json (opset 17).

example:
  vnps export --checkpoint runs/default/best.pt --out app/assets/models
"""


# the ablation switches of ModelConfig (Tables 2-3 of the paper), each on by default
ABLATIONS = {
    "gaussian_pyramid": "full-resolution level only, no Gaussian pyramid",
    "residual_network": "plain conv stacks, no identity skips",
    "cross_scale_fusion": "one branch, no learned scale weights",
    "ssm_state": "memoryless per-token mixing instead of the SSM recurrence",
    "adaptive_weighting": "a learned fixed step instead of the input-dependent one",
    "global_context": "no squeeze-excitation or context gates",
}


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train", help="train the encoders (example: vnps train data/naip/*.tif --out runs/default)",
        description=TRAIN_HELP, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("maps", nargs="+", type=Path, help="co-registered GeoTIFF dates (bands 1-3 used)")
    p.add_argument("--out", type=Path, required=True, help="run directory (checkpoints, history.json)")
    p.add_argument("--steps", type=int, default=2000, help="total optimisation steps (default 2000)")
    p.add_argument("--batch", type=int, default=24, help="anchors per step (each with 3 positives)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--resume", type=Path, default=None, help="checkpoint to continue from")
    p.add_argument("--checkpoint-every", type=int, default=200, help="steps between checkpoints")
    p.add_argument("--val-fraction", type=float, default=0.25, help="eastern share of the scene held out")
    p.add_argument("--lr", type=float, default=1e-3, help="peak learning rate")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--mamba-blocks", type=int, default=4, choices=(0, 1, 2, 4), help="Mamba blocks")
    p.add_argument("--input-size", type=int, default=96, help="encoder input size S (multiple of 32)")
    p.add_argument("--spatial-grid", type=int, default=0,
                   help="also pool the final map onto an n x n layout grid (0: global pooling only)")
    p.add_argument("--orientation-stem", action="store_true",
                   help="fixed gradient-orientation input stage + pooled orientation descriptor")
    for switch, what in ABLATIONS.items():
        p.add_argument(f"--no-{switch.replace('_', '-')}", dest=switch, action="store_false", help=f"ablation: {what}")
    p.set_defaults(func=run_train)


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export", help="export ONNX encoders (example: vnps export --checkpoint runs/default/best.pt)",
        description=EXPORT_HELP, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--checkpoint", type=Path, required=True, help="a best.pt / last.pt from vnps train")
    p.add_argument("--out", type=Path, default=DEFAULT_MODEL_DIR, help=f"output folder (default {DEFAULT_MODEL_DIR})")
    p.add_argument("--maps", nargs="*", type=Path, default=None, help="dates for the validation figures "
                   "(default: the checkpoint's training data under data/naip)")
    p.add_argument("--int8", action="store_true", help="also try realtime_int8.onnx (kept if recall holds)")
    p.add_argument("--untrained", action="store_true",
                   help="export the checkpoint's architecture with fresh weights (seed 0), for comparisons")
    p.set_defaults(func=run_export)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `train` and `export` subcommands to the vnps CLI."""
    _add_train(subparsers)
    _add_export(subparsers)


def run_train(args: argparse.Namespace, settings: object = None) -> int:
    """Entry point of `vnps train`."""
    from app.nn.train import TrainConfig, train

    tc = TrainConfig(
        steps=args.steps, batch=args.batch, seed=args.seed, lr=args.lr, val_fraction=args.val_fraction,
        checkpoint_every=args.checkpoint_every, threads=args.threads,
        command="vnps " + shlex.join(sys.argv[1:]),
    )
    mc = ModelConfig(mamba_blocks=args.mamba_blocks, input_size=args.input_size,
                     orientation_stem=args.orientation_stem, spatial_grid=args.spatial_grid,
                     **{switch: getattr(args, switch) for switch in ABLATIONS})
    history = train(list(args.maps), args.out, tc, mc, resume=args.resume)
    last = history["validation"][-1] if history["validation"] else history["untrained"]
    print(f"done: recall@1 {last['recall_at_1']:.3f}, recall@5 {last['recall_at_5']:.3f}, "
          f"median error {last['median_error_m']:.0f} m (untrained recall@1 {history['untrained']['recall_at_1']:.3f})")
    return 0


def run_export(args: argparse.Namespace, settings: object = None) -> int:
    """Entry point of `vnps export`."""
    from app.nn.export import export_checkpoint

    manifest = export_checkpoint(args.checkpoint, args.out, maps=args.maps, int8=args.int8, untrained=args.untrained)
    print(f"wrote {args.out}: version {manifest['version']}, validation {manifest['validation']}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (`python -m app.nn.commands train ...`) until app.cli wires `register`."""
    parser = argparse.ArgumentParser(prog="vnps", description="VNPS training commands")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
