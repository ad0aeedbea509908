"""How well can any score tell a new ETH-80 instance from an unseen view of a learned one?

An offline comparison for `new_instance` (docs/evaluation.md): it asks what the features allow, not what the
server answers. The protocol is the robot evaluation's `calibration` one: per seed, one random instance of
each category is held out and V random views of every other instance are learned; the test set is every view
of the held-out instances (new instances) and every unseen view of the learned ones. For each score it
reports the AUROC and the share of new-instance views above the threshold that flags exactly 10 % of the
learned instances' unseen views: an oracle threshold, chosen on the test answers themselves, so no served
threshold can do better with that score.

Features come from lore's evaluation cache (`lore-lab eval --cache-dir`, the preprocessing given by
`--preprocess`, the masks beside the views), read with the record layout and key of `src/eval/cache.rs`. The
colour score uses a hue × saturation × value histogram of the mask's foreground, compared by the Hellinger
distance.

    cargo build --release --workspace && target/release/lore-lab eval ../shared/data/eth80 --protocols loo --runs 1 --modalities rgb --cache-dir ./lore-cache
    python3 -m venv /tmp/bound-venv && /tmp/bound-venv/bin/pip install numpy pillow
    /tmp/bound-venv/bin/python tools/instance_novelty_bound.py ../shared/data/eth80 ./lore-cache
"""

import argparse
import glob
import hashlib
import os
import struct

import numpy as np
from PIL import Image


def read_cache(folder):
    """Every record of every segment: key -> (RGB feature vector, surface-normals vector or None)."""
    entries = {}
    for segment in glob.glob(os.path.join(folder, "*.features")):
        data = open(segment, "rb").read()
        at = 0
        while at + 40 <= len(data):
            n_rgb, n_normals = struct.unpack_from("<II", data, at + 32)
            end = at + 40 + 4 * (n_rgb + n_normals)
            if n_rgb == 0 or n_rgb > 1 << 16 or end > len(data):
                break  # a torn tail: the writer was interrupted
            rgb = np.frombuffer(data, "<f4", n_rgb, at + 40)
            normals = np.frombuffer(data, "<f4", n_normals, at + 40 + 4 * n_rgb) if n_normals else None
            entries[data[at : at + 32]] = (rgb, normals)
            at = end
    return entries


def cache_key(rgb, depth, mask, preprocess="full"):
    """The key `src/eval/cache.rs` files a view's vectors under: a hash of its RGB, depth and mask files."""
    digest = hashlib.sha256(b"lore-eval-view-v1\0" + preprocess.encode())
    for path in (rgb, depth, mask):
        if path is None:
            digest.update(b"\0")
        else:
            data = open(path, "rb").read()
            digest.update(b"\1" + struct.pack("<Q", len(data)) + data)
    return digest.digest()


def colour_histogram(rgb, mask):
    image = Image.open(rgb).convert("HSV")
    pixels = np.asarray(image).reshape(-1, 3).astype(np.int64)
    if mask is not None:
        keep = np.asarray(Image.open(mask).convert("L").resize(image.size)).reshape(-1) > 127
        if keep.sum() > 50:
            pixels = pixels[keep]
    bins = (pixels[:, 0] * 16 // 256) * 16 + (pixels[:, 1] * 4 // 256) * 4 + pixels[:, 2] * 4 // 256
    counts = np.bincount(bins, minlength=256).astype(np.float64)
    return np.sqrt(counts / counts.sum())  # Hellinger: Euclidean distance between square roots


def load(root, cache, preprocess):
    entries = read_cache(cache)
    cnn, colour, categories, instances = [], [], [], []
    for category in sorted(os.listdir(root)):
        for instance in sorted(os.listdir(os.path.join(root, category))):
            for rgb in sorted(glob.glob(os.path.join(root, category, instance, "*.jpg"))):
                mask = rgb[:-4] + "-mask.png"
                mask = mask if os.path.exists(mask) else None
                key = cache_key(rgb, None, mask, preprocess)  # ETH-80 has no depth
                if key not in entries:
                    raise SystemExit(
                        f"{rgb} is not in the cache: run `lore-lab eval --preprocess {preprocess}` with --cache-dir {cache}"
                    )
                cnn.append(entries[key][0])
                colour.append(colour_histogram(rgb, mask))
                categories.append(category)
                instances.append(instance)
    cnn = np.stack(cnn).astype(np.float64)
    cnn /= np.linalg.norm(cnn, axis=1, keepdims=True)
    return cnn, np.stack(colour), np.array(categories), np.array(instances)


def squared_distances(a, b):
    return np.maximum((a**2).sum(1)[:, None] + (b**2).sum(1)[None, :] - 2 * a @ b.T, 0)


def novelty_scores(train, train_instances, train_categories, test):
    """Per score name, one value per test row; larger = more likely a new instance."""
    labels = np.unique(train_instances)
    of = np.searchsorted(labels, train_instances)
    category = np.array([train_categories[of == i][0] for i in range(len(labels))])
    # Shared within-instance covariance plus a ridge of its mean variance: a scale-free stand-in for lore's
    # absolute `whiten.shrinkage`, which is tuned to its own feature scale.
    centred = train - np.stack([train[of == i].mean(0) for i in range(len(labels))])[of]
    covariance = centred.T @ centred / max(1, len(train) - len(labels))
    shrink = np.trace(covariance) / len(covariance)
    whiten = np.linalg.cholesky(np.linalg.inv(covariance + shrink * np.eye(len(covariance))))
    scores = {}
    for name, (a, b) in {"plain": (test, train), "whitened": (test @ whiten, train @ whiten)}.items():
        d = np.sqrt(squared_distances(a, b))
        nearest = np.stack([d[:, of == i].min(1) for i in range(len(labels))], 1)
        # Each instance's scale: the median distance of its views to their nearest sibling view, pooled over
        # its category, so that tight categories (apples) and spread ones (dogs) are judged alike.
        own = np.sqrt(squared_distances(b, b))
        np.fill_diagonal(own, np.inf)
        spread = np.array([np.median(own[np.ix_(of == i, of == i)].min(1)) for i in range(len(labels))])
        scale = np.array([np.median(spread[category == c]) for c in category])
        r = np.sort(nearest / scale[None, :], 1)
        scores[f"{name} nearest view"] = np.sort(nearest, 1)[:, 0]
        scores[f"{name} 2r1 - r2, scaled per category"] = 2 * r[:, 0] - r[:, 1]
    return scores


def auroc(new, learned):
    values = np.concatenate([new, learned])
    _, inverse, counts = np.unique(values, return_inverse=True, return_counts=True)
    order = np.argsort(values, kind="mergesort")
    ranks = np.empty(len(values))
    ranks[order] = np.arange(1, len(values) + 1)
    ranks = (np.bincount(inverse, ranks) / counts)[inverse]  # ties share their mean rank
    return (ranks[: len(new)].sum() - len(new) * (len(new) + 1) / 2) / (len(new) * len(learned))


def robust_z(v):
    return (v - np.median(v)) / (np.quantile(v, 0.75) - np.quantile(v, 0.25) + 1e-12)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("eth80")
    parser.add_argument("cache")
    parser.add_argument("--views", default="6,3", help="learned views per instance, comma-separated")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--false-positive-rate", type=float, default=0.10)
    parser.add_argument("--preprocess", default="full", choices=["full", "plain"], help="as `lore-lab eval --preprocess`")
    args = parser.parse_args()

    cnn, colour, categories, instances = load(args.eth80, args.cache, args.preprocess)
    rng = np.random.default_rng(0)
    print(f"{len(cnn)} views; oracle threshold at {args.false_positive_rate:.0%} of learned instances' unseen views")
    for views in [int(v) for v in args.views.split(",")]:
        pooled = {}
        for _ in range(args.seeds):
            train, new, learned = [], [], []
            for category in np.unique(categories):
                members = np.unique(instances[categories == category])
                held_out = rng.choice(members)
                for instance in members:
                    rows = np.flatnonzero(instances == instance)
                    if instance == held_out:
                        new.extend(rows)
                        continue
                    picked = rng.choice(rows, size=views, replace=False)
                    train.extend(picked)
                    learned.extend(np.setdiff1d(rows, picked))
            test = np.array(new + learned)
            is_new = np.arange(len(test)) < len(new)
            scores = {}
            for feature, x in (("CNN", cnn), ("colour", colour)):
                for name, value in novelty_scores(x[train], instances[train], categories[train], x[test]).items():
                    scores[f"{feature}, {name}"] = value
            best = "whitened 2r1 - r2, scaled per category"
            scores[f"CNN + colour, {best} (robust z-scores summed)"] = robust_z(scores[f"CNN, {best}"]) + robust_z(
                scores[f"colour, {best}"]
            )
            for name, value in scores.items():
                pooled.setdefault(name, ([], []))
                pooled[name][0].append(value[is_new])
                pooled[name][1].append(value[~is_new])
        print(f"\n{views} learned views per instance, {args.seeds} seeds pooled")
        print("| score | AUROC | new-instance views flagged |")
        print("|---|---|---|")
        for name, (new_scores, learned_scores) in pooled.items():
            new_scores, learned_scores = np.concatenate(new_scores), np.concatenate(learned_scores)
            threshold = np.quantile(learned_scores, 1 - args.false_positive_rate)
            flagged = (new_scores > threshold).mean()
            print(f"| {name} | {auroc(new_scores, learned_scores):.3f} | {flagged:.1%} |")


if __name__ == "__main__":
    main()
