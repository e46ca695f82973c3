"""``uniskill-data skills extract|eval|eval-fsd``: z from a trained run, how it clusters, and how well FSD predicts."""

from __future__ import annotations

import argparse
import json

from uniskill_data.cli._args import output_file, positive_int


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be more than 0, got {v}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("skills", help="extract skills (z) with a trained run, and evaluate them")
    what = p.add_subparsers(dest="skills_command", required=True, metavar="ACTION")

    e = what.add_parser("extract", help="z for every frame: pairs (I_t, I_min(t+k, last)), one parquet row per frame")
    e.add_argument("run", help="a run folder of `uniskill-data train skills`")
    e.add_argument("input", help="a built dataset (dir or manifest.json), a LeRobot dataset, a video file or a folder of videos")
    e.add_argument("--camera", help="with a LeRobot dataset: its image key (default: its first camera)")
    e.add_argument("--out", required=True, type=output_file(".parquet"), metavar="SKILLS.parquet")
    k = e.add_mutually_exclusive_group()
    k.add_argument("--k-frames", type=positive_int, metavar="N", help="k in source frames (default 20, the paper's)")
    k.add_argument("--k-seconds", type=_positive_float, metavar="S", help="k in seconds instead")
    e.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    e.add_argument("--batch-size", type=positive_int, default=64)
    e.set_defaults(func=run_extract)

    v = what.add_parser("eval", help="k-means accuracy of z by label and by embodiment (Hungarian-matched)")
    v.add_argument("skills", help="a parquet file from `skills extract`")
    v.add_argument("--label", default="language", help="the column to cluster by (default: language)")
    v.add_argument("--json", action="store_true", help="print JSON")
    v.add_argument("--plot", type=output_file(".png", ".svg", ".pdf"), metavar="tsne.png",
                   help="t-SNE of z, colour = label, marker = embodiment")
    v.add_argument("--seed", type=int, default=0)
    v.set_defaults(func=run_eval)

    f = what.add_parser("eval-fsd", help="FSD's prediction vs the copy-I_t baseline on held-out pairs (MSE, PSNR)")
    f.add_argument("run", help="a run folder of `uniskill-data train skills`")
    f.add_argument("manifest", help="a built dataset of held-out episodes (its built pairs are scored)")
    f.add_argument("--limit", type=positive_int, default=256, help="score the first N pairs (default 256)")
    f.add_argument("--json", action="store_true", help="print JSON")
    f.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    f.set_defaults(func=run_eval_fsd)


def run_extract(args: argparse.Namespace) -> int:
    from uniskill_training.extract import extract

    out = extract(args.run, args.input, args.out, k_frames=args.k_frames, k_seconds=args.k_seconds,
                  batch_size=args.batch_size, device=args.device, camera=args.camera)
    print(f"extracted {out['rows']} frames of {out['episodes']} episodes -> {out['out']}")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from uniskill_training.evaluate import evaluate, plot

    res = evaluate(args.skills, label=args.label, seed=args.seed)
    if args.plot:
        res["plot"] = plot(args.skills, args.plot, label=args.label, seed=args.seed)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"{res['file']}: {res['frames']} frames, {res['episodes']} episodes")
    for name in ("label", "embodiment"):
        title = f"by {args.label}" if name == "label" else "by embodiment"
        for how in ("per_frame", "episode_mean"):
            r = res[name][how]
            print(f"  {title:<18} {how:<13} accuracy {r['accuracy']:.3f}  (chance {r['chance']:.3f}, "
                  f"{r['classes']} classes, {r['points']} points)")
    if args.plot:
        print(f"plot      {res['plot']}")
    return 0


def run_eval_fsd(args: argparse.Namespace) -> int:
    from uniskill_training.evaluate_fsd import evaluate_fsd

    res = evaluate_fsd(args.run, args.manifest, limit=args.limit, device=args.device)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"{res['pairs']} pairs of {res['manifest']}")
    for name in ("fsd", "copy_baseline"):
        print(f"  {name:<14} MSE {res[name]['mse']:.5f}  PSNR {res[name]['psnr']:.2f} dB")
    print(f"  FSD {'beats' if res['fsd_better'] else 'does not beat'} the copy-I_t baseline")
    return 0
