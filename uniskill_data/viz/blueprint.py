"""The Rerun layout `inspect` sends with every recording: built around one pair.

    pair row         frame_t | frame_tk | depth_t | depth_tk   (depth panes only when stored)
    pair facts       pairs/<source>/<n>/info
    episode strip    the selected episode as a strip of frames (static, so it shows on every
                     timeline) with every anchor marked, the current pair's span t..t+k boxed
                     and, on ``time``, the frame being played; below it, its k per anchor
    dataset          the manifest summary, k and episode-length histograms per source
    rejects          a tab beside ``dataset``, when the selected episode has stored rejects:
                     each rejected pair (or frame) with its facts and reason

The pair row shows one episode (the first logged, or ``--episode``): a view over every episode's
``frame_t`` would draw them all on top of each other, since each keeps its latest frame.
"""

from __future__ import annotations

from dataclasses import dataclass

# View names are part of the interface: the tests read them back from the .rrd.
PAIR_VIEWS = ("frame_t", "frame_tk")
DEPTH_VIEWS = ("depth_t", "depth_tk")
FACTS, STRIP, ANCHORS = "pair facts", "episode strip", "anchors: k (s) at each t"
MANIFEST, K_HIST, LEN_HIST = "manifest", "k (s) per source", "episode length (s) per source"
REJECTS = "rejects"
MAX_REJECT_VIEWS = 6  # the rest stay in the recording, under rejects/


@dataclass(frozen=True)
class Reject:
    path: str  # rejects/<reason>/<source>/<n>/<i>
    reason: str
    label: str  # the view's name, e.g. "scene_cut: 12 to 40"


@dataclass(frozen=True)
class Selection:
    """The episode the pair views show: its entity folders, and whether it has depth."""

    pairs: str  # pairs/<source>/<n>
    episode: str  # episodes/<source>/<n>
    depth: bool
    rejects: tuple[Reject, ...] = ()


def view_names(depth: bool) -> list[str]:
    return [*PAIR_VIEWS, *(DEPTH_VIEWS if depth else ()), FACTS, STRIP, ANCHORS, MANIFEST, K_HIST, LEN_HIST]


def _rejects(rejects: tuple[Reject, ...]):
    import rerun.blueprint as rrb

    cells = [
        rrb.Vertical(
            rrb.Spatial2DView(origin=f"{r.path}/image", contents="$origin", name=r.label),
            rrb.TextDocumentView(origin=f"{r.path}/info", contents="$origin", name=f"{r.label} (facts)"),
            row_shares=[3, 2],
        )
        for r in rejects[:MAX_REJECT_VIEWS]
    ]
    return rrb.Grid(*cells, name=REJECTS)


def build_blueprint(sel: Selection | None, sources: list[str]):
    """The blueprint for a recording whose pair views show ``sel`` (None: the dataset views only);
    ``sources``: the entity names of the dataset's sources (their histograms)."""
    import rerun as rr
    import rerun.blueprint as rrb

    dataset = rrb.Vertical(
        rrb.TextDocumentView(origin="dataset/manifest", contents="$origin", name=MANIFEST),
        rrb.Horizontal(
            # Listed one by one: an entity filter has no wildcard inside a path, only a `/**` tail.
            rrb.BarChartView(origin="dataset/hist", contents=[f"$origin/{s}/k_seconds" for s in sources], name=K_HIST),
            rrb.BarChartView(origin="dataset/hist", contents=[f"$origin/{s}/episode_seconds" for s in sources],
                             name=LEN_HIST),
        ),
        row_shares=[3, 2],
        name="dataset",
    )
    if sel is None:
        return rrb.Blueprint(dataset, rrb.TimePanel(timeline="pair"))
    images = [f"{sel.pairs}/{v}" for v in (*PAIR_VIEWS, *(DEPTH_VIEWS if sel.depth else ()))]
    pair_row = rrb.Horizontal(
        *(rrb.Spatial2DView(origin=p, contents="$origin", name=p.rsplit("/", 1)[1]) for p in images),
        name="pair",
    )
    k = f"{sel.pairs}/k_seconds"
    strip = rrb.Vertical(
        # The strip image, its anchor marks, the pair's span and the play cursor (viz/strip.py).
        rrb.Spatial2DView(origin=f"{sel.episode}/strip", contents="$origin/**", name=STRIP),
        # Points, not a line: each marker is one anchor (x: t on `time`, y: its k in seconds).
        rrb.TimeSeriesView(origin=k, contents="$origin", name=ANCHORS,
                           overrides={k: rr.SeriesPoints(markers="circle", marker_sizes=4.0)}),
        row_shares=[3, 2],
        name="episode",
    )
    facts = rrb.TextDocumentView(origin=f"{sel.pairs}/info", contents="$origin", name=FACTS)
    right = rrb.Tabs(dataset, _rejects(sel.rejects), active_tab=0) if sel.rejects else dataset
    below = rrb.Horizontal(facts, strip, right, column_shares=[1, 2, 2])
    return rrb.Blueprint(
        rrb.Vertical(pair_row, below, row_shares=[1, 1]),
        rrb.TimePanel(timeline="pair"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
