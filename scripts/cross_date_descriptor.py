"""Train the cross-date patch descriptor and measure it against RootSIFT on guided matching.

Training: NAIP dates (not the 2012 / 2020 acceptance pair; the top three quarters of the quad) and
`bitemporal/dsifn_256`. Validation (chooses nothing but is printed): the bottom quarter of the NAIP
quad across the training dates. Evaluation only (printed, never used to choose): the LEVIR-CD and
WHU-CD 1024 pairs, date A against date B.

The measure: keypoints are detected in each date independently; each keypoint of one date is matched
among the other date's keypoints within a gate around the same position (the engine's guided
matching), with the ratio test; a match is right when it lands within `--tolerance` px of where the
keypoint is. Printed per set: right matches per 100 keypoints and the share of passing matches that
are right, for RootSIFT and the trained descriptor.

    python scripts/cross_date_descriptor.py --steps 1500 --out /tmp/patchnet.pt
"""

from __future__ import annotations

import argparse
import glob
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from app.nn.data import is_excluded, load_rgb
from app.nn.patch_descriptor import (
    PairSet,
    PatchNet,
    cut_patches,
    describe,
    detect_keypoints,
    keypoint_rows,
    sift_keypoints,
    standardise,
    train_descriptor,
)


def gray_of(path: str) -> np.ndarray:
    """A PNG or GeoTIFF's first three bands as gray uint8."""
    if path.endswith(".png"):
        return cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2GRAY)
    return cv2.cvtColor(load_rgb(path), cv2.COLOR_RGB2GRAY)


def aligned(ref: np.ndarray, moving: np.ndarray, reach: int = 8) -> np.ndarray:
    """`moving` shifted onto `ref` by the whole-pixel offset of best normalised correlation (within `reach`)."""
    core = ref[reach:-reach, reach:-reach].astype(np.float32)
    score = cv2.matchTemplate(moving.astype(np.float32), core, cv2.TM_CCOEFF_NORMED)
    _, _, _, (bx, by) = cv2.minMaxLoc(score)
    m = np.float32([[1, 0, reach - bx], [0, 1, reach - by]])
    return cv2.warpAffine(moving, m, (ref.shape[1], ref.shape[0]), borderMode=cv2.BORDER_REFLECT101)


def training_sets(data: Path, features: int) -> tuple[PairSet, list[list[np.ndarray]]]:
    """(training pairs, validation date stacks): NAIP split by rows, DSIFN whole."""
    naip = [gray_of(p) for p in sorted(glob.glob(str(data / "naip_multitemporal_nd" / "*.tif")))
            if not is_excluded(p)]  # never the acceptance pair
    cut = int(naip[0].shape[0] * 0.75)
    top = [g[:cut] for g in naip]
    bottom = [g[cut:] for g in naip]
    places = [top]
    for a in sorted(glob.glob(str(data / "bitemporal" / "dsifn_256" / "A" / "*.png"))):
        ga = gray_of(a)
        gb = aligned(ga, gray_of(a.replace("/A/", "/B/")))
        places.append([ga, gb])
    images = [[cv2.resize(g, None, fx=f, fy=f, interpolation=cv2.INTER_CUBIC) if f != 1 else g for g in place]
              for place in places for f in (1, 2)]  # the coarse rasters also at twice the size: more keypoints
    kps = [[sift_keypoints(g, features) for g in place] for place in images]
    return PairSet(images, kps), [bottom]


def sift_describe(gray: np.ndarray, keypoints: list[cv2.KeyPoint]) -> tuple[np.ndarray, np.ndarray]:
    """(n x 4 keypoint rows, RootSIFT descriptors) of detected keypoints, their octave kept so that each is
    described at its own scale (the rows are those SIFT kept)."""
    kept, d = cv2.SIFT.create().compute(gray, keypoints)
    d = d.astype(np.float32)
    d /= np.maximum(d.sum(axis=1, keepdims=True), 1e-7)
    return keypoint_rows(list(kept)), np.sqrt(d)


def guided_score(da: np.ndarray, pa: np.ndarray, db: np.ndarray, pb: np.ndarray, gate: float, tol: float,
                 ratio: float) -> tuple[int, int]:
    """(right, passing) guided matches from A's keypoints into B's within `gate` px."""
    right = passing = 0
    for i in range(len(pa)):
        near = np.flatnonzero(np.hypot(*(pb - pa[i]).T) <= gate)
        if len(near) < 2:
            continue
        dist = np.linalg.norm(db[near] - da[i], axis=1)
        order = np.argsort(dist)
        if dist[order[0]] < ratio * dist[order[1]]:
            passing += 1
            right += int(np.hypot(*(pb[near[order[0]]] - pa[i])) <= tol)
    return right, passing


def measure(name: str, a: np.ndarray, b: np.ndarray, net: PatchNet, features: int, gate: float, tol: float,
            ratio: float) -> None:
    """Print RootSIFT against the trained descriptor on one date pair."""
    ka, sa = sift_describe(a, detect_keypoints(a, features))
    kb, sb = sift_describe(b, detect_keypoints(b, features))
    if len(ka) < 2 or len(kb) < 2:
        print(f"{name}: too few keypoints")
        return
    rows = []
    for label, fa, fb in (
        ("rootsift", sa, sb),
        ("patchnet", describe(net, standardise(cut_patches(a, ka[:, :2], ka[:, 2], ka[:, 3]))),
         describe(net, standardise(cut_patches(b, kb[:, :2], kb[:, 2], kb[:, 3])))),
    ):
        right, passing = guided_score(fa, ka[:, :2], fb, kb[:, :2], gate, tol, ratio)
        rows.append(f"{label} {100 * right / len(ka):5.1f} right/100kp, {right / max(1, passing):.2f} of {passing}")
    print(f"{name:28s} kp {len(ka):5d}: " + " | ".join(rows), flush=True)


def main() -> None:
    """Train, then print the matching figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("../shared/data"))
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--features", type=int, default=4000)
    ap.add_argument("--gate", type=float, default=24.0)
    ap.add_argument("--tolerance", type=float, default=3.0)
    ap.add_argument("--ratio", type=float, default=0.9)
    ap.add_argument("--out", type=Path, default=None, help="save the trained weights here")
    ap.add_argument("--load", type=Path, default=None, help="skip training, load these weights")
    ap.add_argument("--eval-only-sets", action="store_true", help="also print the held-out LEVIR / WHU pairs")
    args = ap.parse_args()
    torch.set_num_threads(2)
    cv2.setNumThreads(1)
    pairs, validation = training_sets(args.data, args.features)
    t0 = time.time()
    if args.load:
        net = PatchNet()
        net.load_state_dict(torch.load(args.load))
    else:
        net = train_descriptor(pairs, args.steps, args.batch, lr=args.lr)
        print(f"trained {args.steps} steps in {time.time() - t0:.0f} s")
        if args.out:
            torch.save(net.state_dict(), args.out)
    for stack in validation:
        for i in range(0, len(stack) - 1, 2):
            measure(f"naip-val date {i}-{i + 1}", stack[i], stack[i + 1], net, args.features, args.gate,
                    args.tolerance, args.ratio)
    if args.eval_only_sets:
        for ds in ("levir_cd_1024", "whu_cd_1024"):
            for a in sorted(glob.glob(str(args.data / "bitemporal" / ds / "A" / "*.png"))):
                measure(f"{ds[:5]} {Path(a).stem}", gray_of(a), gray_of(a.replace("/A/", "/B/")), net,
                        args.features, args.gate, args.tolerance, args.ratio)


if __name__ == "__main__":
    main()
