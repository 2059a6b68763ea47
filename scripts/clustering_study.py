"""SKFCM against FCM from random initial memberships, on the academic example (SPEC §5.1).

Measures, on the standardised training antecedent samples φ(k, α) (na = nb = 3, α = 0.6):

1. Reproducibility: SKFCM (deterministic) and FCM from a random membership matrix, over
   ``--seeds`` seeds, both choosing the rule count with the same held-out score (one-step test
   MSE of a Takagi–Sugeno model whose consequents are fitted by least squares on the training
   part) and the same growth rule. Spread (max − min) of the chosen rule count and of the final
   objective H; also the spread of H at a fixed c (SKFCM's) over the random starts.
2. "Marginalisation" (paper Fig. 1): mean distance of the centres from the data centroid, for the
   weighted farthest-point candidates and after K-means refinement, for c = 2 … c_max.

Writes ``<out>/metrics.json`` and ``<out>/clustering_study.png``.

    python scripts/clustering_study.py            # the full study (20 seeds)
    python scripts/clustering_study.py --quick    # a few seconds
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import torch

from torchfuzzy.clustering import (
    SKFCM,
    SatisfactoryFCM,
    fcm,
    fuzzy_widths,
    kmeans,
    satisfactory_candidates,
)
from torchfuzzy.datasets import academic_example
from torchfuzzy.experiment import write_json_atomic
from torchfuzzy.regressors import fractional_regressor, max_lag


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", default="runs/clustering_study", help="output folder")
    p.add_argument("--n", type=int, default=1000, help="number of samples of the example")
    p.add_argument("--data-seed", type=int, default=1, help="seed of the academic example")
    p.add_argument("--noise-var", type=float, default=0.01)
    p.add_argument("--alpha", type=float, default=0.6, help="fractional order of φ")
    p.add_argument("--seeds", type=int, default=20, help="random starts of the FCM baseline")
    p.add_argument("--delta", type=float, default=1.0, help="candidate threshold δ")
    p.add_argument("--alpha-w", type=float, default=0.5, help="candidate weight decay α_w")
    p.add_argument("--m", type=float, default=2.0, help="FCM weighting exponent")
    p.add_argument("--rel-tol", type=float, default=1e-3, help="relative score improvement")
    p.add_argument("--max-clusters", type=int, default=12)
    p.add_argument("--c-max", type=int, default=10, help="largest c of the marginalisation scan")
    p.add_argument("--fcm-max-iter", type=int, default=300)
    p.add_argument("--quick", action="store_true", help="tiny settings for a smoke test")
    args = p.parse_args(argv)
    if args.quick:
        args.n, args.seeds, args.max_clusters, args.c_max, args.fcm_max_iter = 300, 3, 5, 4, 30
    return args


def load(args: argparse.Namespace) -> dict[str, torch.Tensor]:
    u, y, _ = academic_example(n=args.n, seed=args.data_seed, noise_var=args.noise_var)
    phi, target = fractional_regressor(u, y, args.alpha, na=3, nb=3, nk=1)
    phi, target = phi[0], target[0]
    n_train = args.n // 2 - max_lag(3, 3, 1)  # rows with k < n/2: the time split of SPEC §5
    mean, std = phi[:n_train].mean(0), phi[:n_train].std(0)
    z = (phi - mean) / std
    return {
        "z_train": z[:n_train],
        "z_test": z[n_train:],
        "phi_train": phi[:n_train],
        "phi_test": phi[n_train:],
        "y_train": target[:n_train],
        "y_test": target[n_train:],
    }


def make_score(data: dict[str, torch.Tensor]):
    """Held-out one-step MSE of a TS model with these centres/widths (eq 10, eq 20 by LS)."""

    def design(z: torch.Tensor, phi: torch.Tensor, centers, widths) -> torch.Tensor:
        logits = -torch.cdist(z, centers).square() / widths.square()
        mu = torch.softmax(logits, dim=1)  # normalised in the log domain
        return (mu.unsqueeze(2) * phi.unsqueeze(1)).reshape(phi.shape[0], -1)

    def score(centers: torch.Tensor, widths: torch.Tensor) -> float:
        A = design(data["z_train"], data["phi_train"], centers, widths)
        G = A.T @ A
        ridge = 1e-8 * G.diagonal().mean() * torch.eye(G.shape[0], dtype=G.dtype)
        theta = torch.linalg.solve(G + ridge, A.T @ data["y_train"])
        err = design(data["z_test"], data["phi_test"], centers, widths) @ theta - data["y_test"]
        return float(err.square().mean())

    return score


def random_fcm_growth(z, score, c0: int, seed: int, args) -> dict:
    """The criticised baseline: FCM from a random membership matrix at every c, same growth."""
    best = None
    bad = 0
    for c in range(c0, args.max_clusters + 1):
        res = fcm(z, c, m=args.m, max_iter=args.fcm_max_iter, random_state=seed)
        s = score(res.centers, fuzzy_widths(z, res.centers, res.membership, args.m))
        rec = {"n_clusters": c, "score": s, "objective": float(res.objective[-1])}
        if best is None or s < best["score"] - args.rel_tol * abs(best["score"]):
            best, bad = rec, 0
        else:
            bad += 1
            if bad >= 1:
                break
    return best


def spread(values: list[float]) -> float:
    return float(max(values) - min(values))


def marginalisation(z: torch.Tensor, c_max: int) -> list[dict]:
    centroid = z.mean(0)
    rows = []
    for c in range(2, c_max + 1):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # delta≈0: we want exactly c farthest points
            cand = satisfactory_candidates(z, delta=1e-12, max_centers=c)
        km = kmeans(z, cand.centers)
        rows.append(
            {
                "n_clusters": c,
                "farthest_point_mean_distance": float((cand.centers - centroid).norm(dim=1).mean()),
                "kmeans_mean_distance": float((km.centers - centroid).norm(dim=1).mean()),
            }
        )
    return rows


def plot(path: Path, metrics: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    rnd = metrics["random_fcm"]["runs"]
    sk = metrics["skfcm"]
    ax[0].scatter(range(len(rnd)), [r["objective"] for r in rnd], label="random FCM (chosen c)")
    ax[0].scatter(
        range(len(rnd)),
        metrics["random_fcm"]["objective_at_skfcm_c"],
        marker="x",
        label=f"random FCM at c={sk['n_clusters']}",
    )
    ax[0].axhline(sk["objective"][0], color="k", label=f"SKFCM (c={sk['n_clusters']})")
    ax[0].set(xlabel="seed", ylabel="final objective H", title="Final objective over seeds")
    ax[0].legend(fontsize=8)
    ax[1].scatter(range(len(rnd)), [r["n_clusters"] for r in rnd], label="random FCM")
    ax[1].plot(range(len(rnd)), sk["n_clusters_runs"], "k-", label="SKFCM")
    ax[1].set(xlabel="seed", ylabel="rules", title="Chosen rule count")
    ax[1].legend(fontsize=8)
    mg = metrics["marginalisation"]
    cs = [r["n_clusters"] for r in mg["rows"]]
    ax[2].plot(
        cs,
        [r["farthest_point_mean_distance"] for r in mg["rows"]],
        "o-",
        label="farthest-point candidates",
    )
    ax[2].plot(cs, [r["kmeans_mean_distance"] for r in mg["rows"]], "s-", label="after K-means")
    ax[2].axhline(mg["data_mean_distance"], color="gray", ls="--", label="data (mean)")
    ax[2].set(xlabel="c", ylabel="mean ‖c_i − centroid‖", title="Marginalisation")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> dict:
    args = parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = load(args)
    z = data["z_train"]
    score = make_score(data)

    def skfcm() -> SKFCM:
        return SKFCM(
            delta=args.delta,
            alpha_w=args.alpha_w,
            m=args.m,
            rel_tol=args.rel_tol,
            max_clusters=args.max_clusters,
            fcm_max_iter=args.fcm_max_iter,
        ).fit(z, score=score)

    # SKFCM has no seed: the repeats show that nothing varies between runs.
    runs = [skfcm() for _ in range(args.seeds)]
    sk = runs[0]
    c0 = sk.candidates_.centers.shape[0]
    rnd = [random_fcm_growth(z, score, c0, seed, args) for seed in range(args.seeds)]
    at_c = [
        float(
            fcm(
                z, sk.n_clusters_, m=args.m, max_iter=args.fcm_max_iter, random_state=seed
            ).objective[-1]
        )
        for seed in range(args.seeds)
    ]
    sat = SatisfactoryFCM(delta=args.delta, alpha_w=args.alpha_w, m=args.m).fit(z)
    centroid = z.mean(0)
    metrics = {
        "settings": {k: v for k, v in vars(args).items()},
        "data": {"n_train_samples": z.shape[0], "d": z.shape[1], "n_candidates": c0},
        "skfcm": {
            "n_clusters": sk.n_clusters_,
            "n_clusters_runs": [r.n_clusters_ for r in runs],
            "n_clusters_spread": spread([r.n_clusters_ for r in runs]),
            "objective": [float(r.objective_[-1]) for r in runs],
            "objective_spread": spread([float(r.objective_[-1]) for r in runs]),
            "bit_identical_centres": all(
                torch.equal(r.cluster_centers_, sk.cluster_centers_) for r in runs
            ),
            "score": min(h["score"] for h in sk.history_ if h["score"] is not None),
            "stop_reason": sk.stop_reason_,
            "collapse": sk.collapse_,
            "history": sk.history_,
            "widths": sk.widths_.tolist(),
        },
        "random_fcm": {
            "runs": rnd,
            "n_clusters_spread": spread([r["n_clusters"] for r in rnd]),
            "n_clusters_values": sorted({r["n_clusters"] for r in rnd}),
            "objective_spread": spread([r["objective"] for r in rnd]),
            "score_min": min(r["score"] for r in rnd),
            "score_max": max(r["score"] for r in rnd),
            "objective_at_skfcm_c": at_c,
            "objective_at_skfcm_c_spread": spread(at_c),
            "objective_at_skfcm_c_std": float(torch.tensor(at_c).std()) if len(at_c) > 1 else 0.0,
        },
        "satisfactory_fcm": {
            "n_clusters": sat.n_clusters_,
            "objective": float(sat.objective_[-1]),
            "score": score(sat.cluster_centers_, sat.widths_),
            "collapse": sat.collapse_,
        },
        "marginalisation": {
            "data_mean_distance": float((z - centroid).norm(dim=1).mean()),
            "data_max_distance": float((z - centroid).norm(dim=1).max()),
            "rows": marginalisation(z, args.c_max),
        },
        "environment": {
            "torch": torch.__version__,
            "python": platform.python_version(),
            "machine": platform.machine(),
            "seconds": None,
        },
    }
    metrics["environment"]["seconds"] = round(time.perf_counter() - t0, 2)
    write_json_atomic(out / "metrics.json", metrics)
    plot(out / "clustering_study.png", metrics)
    return metrics


if __name__ == "__main__":
    main()
