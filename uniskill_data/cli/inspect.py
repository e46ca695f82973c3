"""``uniskill-data inspect DIR --save FILE.rrd [--limit N] [--source NAME] [--episode ID] [--latents-preview] [--spawn | --serve]``

The recording comes with a layout built around one pair (``viz/blueprint.py``)."""

from __future__ import annotations

import argparse
import time

from uniskill_data.cli._args import nonnegative_int, output_file


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inspect", help="show a built dataset in Rerun (episodes, pairs, k, metadata)")
    p.add_argument("dataset", help="dataset directory")
    p.add_argument("--save", metavar="FILE.rrd", type=output_file(".rrd"),
                   help="write a Rerun recording to this file (.rrd; its folder must exist)")
    p.add_argument("--limit", type=nonnegative_int, default=20, help="log at most N episodes (default 20; 0 = all)")
    p.add_argument("--source", metavar="NAME", help="only the episodes of this source (its name in the manifest)")
    p.add_argument("--episode", metavar="ID",
                   help="only this episode (its episode id; the pair views show it); with --source, of that source")
    p.add_argument("--latents-preview", action="store_true",
                   help="also log the VAE decoder's image of each stored latent beside the frame (loads the VAE)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--spawn", action="store_true", help="open a local Rerun viewer")
    g.add_argument("--serve", action="store_true", help="serve over gRPC for a remote viewer (Ctrl-C to stop)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uniskill_data.errors import UniskillError
    from uniskill_data.viz.rerun_export import export

    if not (args.save or args.spawn or args.serve):
        raise UniskillError("inspect needs --save FILE.rrd, --spawn or --serve")
    where = f" to {args.save}" if args.save else ""

    def report(counts: dict) -> None:
        print(f"logged {counts['episodes']} episodes and {counts['pairs']} pairs{where}", flush=True)

    def serve_until_interrupted(counts: dict) -> None:  # the recording is closed when this returns
        report(counts)
        print(f"serving at {counts['url']}  (open it with: rerun {counts['url']}); Ctrl-C to stop", flush=True)
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass

    counts = export(args.dataset, args.save, limit=args.limit or None, spawn=args.spawn, serve=args.serve,
                    source=args.source, episode=args.episode, latents_preview=args.latents_preview,
                    while_served=serve_until_interrupted)
    if not args.serve:
        report(counts)
    return 0
