"""``skills eval``: how well z clusters by a label (the task, the language) and by embodiment.

K-means with K = the number of classes (k-means++ seeding, several seeded restarts, the lowest
inertia kept), clusters matched to classes one-to-one by the Hungarian method
(scipy.optimize.linear_sum_assignment), accuracy = matched share. Reported per frame and over
episode-mean z. Chance is the largest class's share. scikit-learn is not a dependency, so k-means
and t-SNE are implemented here in numpy (exact t-SNE: fine for a few thousand points).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uniskill_training.errors import TrainError


def kmeans(x: np.ndarray, k: int, *, seed: int = 0, restarts: int = 8, iters: int = 100) -> np.ndarray:
    """Cluster labels of the rows of ``x``."""
    best, best_inertia = None, np.inf
    for r in range(restarts):
        rng = np.random.default_rng([seed, r])
        centres = _plus_plus(x, k, rng)
        labels = np.zeros(len(x), dtype=int)
        for it in range(iters):
            d = ((x[:, None, :] - centres[None]) ** 2).sum(-1)
            new = d.argmin(1)
            if it and np.array_equal(new, labels):
                break
            labels = new
            for c in range(k):
                members = x[labels == c]
                # an emptied cluster restarts at the point farthest from its centre
                centres[c] = members.mean(0) if len(members) else x[d.min(1).argmax()]
        inertia = ((x - centres[labels]) ** 2).sum()
        if inertia < best_inertia:
            best, best_inertia = labels, inertia
    return best


def _plus_plus(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    centres = [x[rng.integers(len(x))]]
    for _ in range(1, k):
        d = np.min([((x - c) ** 2).sum(1) for c in centres], axis=0)
        p = d / d.sum() if d.sum() > 0 else np.full(len(x), 1 / len(x))
        centres.append(x[rng.choice(len(x), p=p)])
    return np.array(centres, dtype=np.float64)


def matched_accuracy(clusters: np.ndarray, labels: np.ndarray) -> float:
    """The share of points whose cluster maps to their label, clusters matched one-to-one."""
    from scipy.optimize import linear_sum_assignment

    cs, ci = np.unique(clusters, return_inverse=True)
    ls, li = np.unique(labels, return_inverse=True)
    counts = np.zeros((len(cs), len(ls)), dtype=int)
    np.add.at(counts, (ci, li), 1)
    rows, cols = linear_sum_assignment(-counts)
    return float(counts[rows, cols].sum() / len(labels))


def cluster_score(z: np.ndarray, labels: np.ndarray, seed: int = 0) -> dict:
    classes, counts = np.unique(labels, return_counts=True)
    k = len(classes)
    acc = matched_accuracy(kmeans(_standardise(z), k, seed=seed), labels) if k > 1 else 1.0
    return {"accuracy": acc, "chance": float(counts.max() / counts.sum()), "classes": int(k), "points": int(len(z))}


def _standardise(z: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=np.float64)
    return (z - z.mean(0)) / (z.std(0) + 1e-8)


def load_skills(path: str | Path):
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (OSError, ValueError) as exc:
        raise TrainError(f"{path}: not a skills parquet file ({exc})") from None
    cols = table.column_names
    if "z" not in cols:
        raise TrainError(f"{path}: no z column (columns: {', '.join(cols)}); make it with `uniskill-data skills extract`")
    z = np.asarray(table.column("z").combine_chunks().flatten()).reshape(table.num_rows, -1)
    return table, z


def evaluate(path: str | Path, label: str = "language", seed: int = 0) -> dict:
    table, z = load_skills(path)
    if label not in table.column_names:
        raise TrainError(f"{path}: no column {label!r} to use as --label (columns: {', '.join(table.column_names)})")
    lab = np.asarray([str(v) for v in table.column(label).to_pylist()])
    emb = np.asarray([str(v) for v in table.column("embodiment").to_pylist()])
    ep = np.asarray([f"{s}/{e}/{c}" for s, e, c in zip(*(table.column(k).to_pylist() for k in ("source", "episode_id", "camera")))])
    keys, inv = np.unique(ep, return_inverse=True)
    mean_z = np.zeros((len(keys), z.shape[1]))
    np.add.at(mean_z, inv, z)
    mean_z /= np.bincount(inv)[:, None]
    first = np.array([np.flatnonzero(inv == i)[0] for i in range(len(keys))])
    out = {"file": str(path), "label": label, "frames": int(len(z)), "episodes": int(len(keys))}
    for name, values in (("label", lab), ("embodiment", emb)):
        out[name] = {"per_frame": cluster_score(z, values, seed), "episode_mean": cluster_score(mean_z, values[first], seed)}
    return out


def tsne(x: np.ndarray, *, perplexity: float = 30.0, iters: int = 500, seed: int = 0) -> np.ndarray:
    """Exact t-SNE (van der Maaten & Hinton 2008): Gaussian affinities at the given perplexity,
    Student-t in 2-D, gradient descent with momentum and early exaggeration."""
    x = _standardise(x)
    n = len(x)
    perplexity = min(perplexity, max(1.0, (n - 1) / 3))
    d = ((x[:, None] - x[None]) ** 2).sum(-1)
    p = np.zeros((n, n))
    target = np.log(perplexity)
    for i in range(n):  # binary search of each point's precision for the wanted entropy
        lo, hi, beta = 0.0, np.inf, 1.0
        di = np.delete(d[i], i)
        for _ in range(64):
            w = np.exp(-(di - di.min()) * beta)
            pi = w / w.sum()
            h = -(pi * np.log(pi + 1e-12)).sum()
            if abs(h - target) < 1e-5:
                break
            if h > target:
                lo, beta = beta, beta * 2 if hi == np.inf else (beta + hi) / 2
            else:
                hi, beta = beta, (beta + lo) / 2
        p[i, np.arange(n) != i] = pi
    p = (p + p.T) / (2 * n)
    p = np.maximum(p, 1e-12)
    rng = np.random.default_rng(seed)
    y = rng.normal(0, 1e-4, (n, 2))
    velocity = np.zeros_like(y)
    for it in range(iters):
        exaggerate = 12.0 if it < 100 else 1.0
        sq = ((y[:, None] - y[None]) ** 2).sum(-1)
        num = 1 / (1 + sq)
        np.fill_diagonal(num, 0)
        q = np.maximum(num / num.sum(), 1e-12)
        pq_ = (exaggerate * p - q) * num
        grad = 4 * (pq_.sum(1)[:, None] * y - pq_ @ y)
        velocity = (0.5 if it < 250 else 0.8) * velocity - 200.0 * grad
        y = y + velocity
        y -= y.mean(0)
    return y


def plot(path: str | Path, out: str | Path, label: str = "language", max_points: int = 2000, seed: int = 0) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table, z = load_skills(path)
    lab = np.asarray([str(v) for v in table.column(label).to_pylist()])
    emb = np.asarray([str(v) for v in table.column("embodiment").to_pylist()])
    if len(z) > max_points:  # exact t-SNE is O(n^2): a seeded sample of the frames
        keep = np.sort(np.random.default_rng(seed).choice(len(z), max_points, replace=False))
        z, lab, emb = z[keep], lab[keep], emb[keep]
    y = tsne(z, seed=seed)
    markers = "os^vD<>pP*Xh"
    fig, ax = plt.subplots(figsize=(7, 6))
    colours = {v: plt.cm.tab10(i % 10) for i, v in enumerate(np.unique(lab))}
    for mi, e in enumerate(np.unique(emb)):
        for v in np.unique(lab):
            m = (emb == e) & (lab == v)
            if m.any():
                ax.scatter(y[m, 0], y[m, 1], s=12, color=colours[v], marker=markers[mi % len(markers)],
                           label=f"{v} / {e}", alpha=0.8)
    ax.set_title(f"t-SNE of z: colour = {label}, marker = embodiment")
    ax.set_xticks([]), ax.set_yticks([])
    ax.legend(fontsize=6, markerscale=1.5, loc="best")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return str(out)
