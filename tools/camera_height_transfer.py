"""Which distance carries RGB-D objects learned at one camera height to the others?

An offline comparison for the `cross` protocol's camera heights (docs/evaluation.md), on the RGB-D Object
Dataset subset (Lai, Bo, Ren & Fox 2011): per object N evenly spaced crops of sequence 1 (the lowest camera)
are learned, as `cross` does, and every crop of sequences 2 and 4 is labelled by its nearest learned crop
under each distance: cosine (Euclidean on unit vectors), and Mahalanobis under the shared within-category
covariance of the learned crops, shrunk by lore's absolute ridge (`whiten.shrinkage`, 1e-4), by a share `rho`
of the mean variance (`(1 - rho) S + rho * mean variance * I`), or by the share Chen et al.'s (2010) oracle
approximating shrinkage estimates from the learned crops. 1-NN over the learned crops stands in for the
network's nodes.

Features come from lore's evaluation cache (`lore-lab eval --cache-dir`, preprocessing `full`), fused as the
server fuses them by default (each modality's vector normalised, averaged, normalised again).

    cargo build --release --workspace && target/release/lore-lab eval ../shared/data/rgbd-washington --protocols lso --runs 1 --modalities average --cache-dir ./lore-cache
    python3 -m venv /tmp/bound-venv && /tmp/bound-venv/bin/pip install numpy pillow
    /tmp/bound-venv/bin/python tools/camera_height_transfer.py ../shared/data/rgbd-washington ./lore-cache
"""

import argparse
import glob
import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from instance_novelty_bound import cache_key, read_cache, squared_distances  # noqa: E402

CROP = re.compile(r"(?P<object>.+)_(?P<sequence>\d+)_(?P<frame>\d+)_crop\.png$")


def unit(v):
    return v / np.linalg.norm(v)


def load(root, cache):
    entries = read_cache(cache)
    crops = []
    for path in sorted(glob.glob(os.path.join(root, "*", "*", "*_crop.png"))):
        match = CROP.match(os.path.basename(path))
        stem = path[: -len("_crop.png")]
        depth, mask = stem + "_depthcrop.png", stem + "_maskcrop.png"
        key = cache_key(path, depth if os.path.exists(depth) else None, mask if os.path.exists(mask) else None)
        if key not in entries:
            raise SystemExit(f"{path} is not in the cache: run `lore-lab eval` with --cache-dir {cache} first")
        rgb, normals = entries[key]
        fused = unit(rgb.astype(np.float64))
        if normals is not None:
            fused = unit(fused + unit(normals.astype(np.float64)))
        category = os.path.basename(os.path.dirname(os.path.dirname(path)))
        crops.append((category, int(match["sequence"]), int(match["frame"]), fused))
    return crops


def oracle_approximating_shrinkage(covariance, samples):
    p = len(covariance)
    trace, trace_of_square = np.trace(covariance), (covariance * covariance).sum()
    numerator = (1 - 2 / p) * trace_of_square + trace * trace
    denominator = (samples + 1 - 2 / p) * (trace_of_square - trace * trace / p)
    return min(1.0, numerator / denominator)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("washington")
    parser.add_argument("cache")
    parser.add_argument("--per-object", default="12,3", help="learned crops per object, comma-separated")
    args = parser.parse_args()

    crops = load(args.washington, args.cache)
    categories = sorted({c[0] for c in crops})
    print("| learned per object | distance | height 2 | height 4 |")
    print("|---|---|---|---|")
    for per_object in [int(n) for n in args.per_object.split(",")]:
        learned = []
        for category in categories:
            lowest = sorted((c for c in crops if c[0] == category and c[1] == 1), key=lambda c: c[2])
            learned += [lowest[i] for i in np.linspace(0, len(lowest) - 1, per_object).round().astype(int)]
        x = np.stack([c[3] for c in learned])
        y = np.array([c[0] for c in learned])
        deviations = x - np.stack([x[y == c].mean(0) for c in categories])[np.searchsorted(categories, y)]
        samples = len(x) - len(categories)
        covariance = deviations.T @ deviations / samples
        mean_variance = np.trace(covariance) / len(covariance)
        identity = np.eye(len(covariance))
        oas = oracle_approximating_shrinkage(covariance, samples)
        distances = {"cosine": None, "whitened, ridge 1e-4 (lore's default)": covariance + 1e-4 * identity}
        for rho in (0.5, 0.9, 0.95):
            distances[f"whitened, rho {rho}"] = (1 - rho) * covariance + rho * mean_variance * identity
        distances[f"whitened, OAS (rho {oas:.2f})"] = (1 - oas) * covariance + oas * mean_variance * identity
        for name, shrunk in distances.items():
            whiten = identity if shrunk is None else np.linalg.cholesky(np.linalg.inv(shrunk))
            accuracy = []
            for sequence in (2, 4):
                asked = [c for c in crops if c[1] == sequence]
                nearest = squared_distances(np.stack([c[3] for c in asked]) @ whiten, x @ whiten).argmin(1)
                accuracy.append((y[nearest] == np.array([c[0] for c in asked])).mean())
            print(f"| {per_object} | {name} | {accuracy[0]:.1%} | {accuracy[1]:.1%} |")


if __name__ == "__main__":
    main()
