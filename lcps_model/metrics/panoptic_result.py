"""The result of a panoptic evaluation and its printable table.

Kept apart from the evaluator so callers that only read results (reporting, benchmarks) need not
know how the statistics are accumulated.
"""

from __future__ import annotations

from dataclasses import dataclass

# JSON key -> attribute, in the order the JSON dict lists them.
_JSON_KEYS = (
    ("PQ", "pq"), ("PQ_dagger", "pq_dagger"), ("SQ", "sq"), ("RQ", "rq"),
    ("PQ_th", "pq_th"), ("SQ_th", "sq_th"), ("RQ_th", "rq_th"),
    ("PQ_st", "pq_st"), ("SQ_st", "sq_st"), ("RQ_st", "rq_st"), ("mIoU", "miou"),
)


@dataclass(frozen=True)
class PanopticResult:
    """Panoptic and semantic scores accumulated over every frame given to the evaluator.

    All scores are fractions in [0, 1] (multiply by 100 for the percentages papers print).
    ``pq``, ``sq``, ``rq`` and ``miou`` are means over every evaluated class (all classes but the
    ignore class; a class absent from both prediction and ground truth counts 0), ``*_th`` over the
    thing classes, ``*_st`` over the stuff classes. ``pq_dagger`` is the mean of PQ over things and
    IoU over stuff. ``per_class`` maps each evaluated class name, in class-id order, to
    ``{"pq", "sq", "rq", "iou"}``. ``num_points`` counts every point given to ``update``;
    ``num_ignored_points`` those removed because their ground truth is the ignore class.
    """

    pq: float
    pq_dagger: float
    sq: float
    rq: float
    pq_th: float
    sq_th: float
    rq_th: float
    pq_st: float
    sq_st: float
    rq_st: float
    miou: float
    per_class: dict[str, dict[str, float]]
    thing_names: tuple[str, ...] = ()
    stuff_names: tuple[str, ...] = ()
    num_frames: int = 0
    num_points: int = 0
    num_ignored_points: int = 0

    def to_json_dict(self) -> dict:
        """JSON-ready copy: keys PQ, PQ_dagger, SQ, RQ, PQ_th, SQ_th, RQ_th, PQ_st, SQ_st, RQ_st,
        mIoU (floats, fractions) and per_class (class name -> {PQ, SQ, RQ, IoU})."""
        out: dict = {key: float(getattr(self, attr)) for key, attr in _JSON_KEYS}
        out["per_class"] = {
            name: {"PQ": float(v["pq"]), "SQ": float(v["sq"]), "RQ": float(v["rq"]),
                   "IoU": float(v["iou"])}
            for name, v in self.per_class.items()
        }
        return out


def format_table(res: PanopticResult) -> str:
    """Per-class table (percentages, two decimals) followed by the thing / stuff / all summaries.

    Returns a multi-line string without a trailing newline, ready for ``print``.
    """
    things, stuff = set(res.thing_names), set(res.stuff_names)
    width = max([len("class")] + [len(n) for n in res.per_class])
    header = f"{'class':<{width}}  type   {'PQ':>6}  {'SQ':>6}  {'RQ':>6}  {'IoU':>6}"
    rule = "-" * len(header)
    lines = [header, rule]
    for name, v in res.per_class.items():
        kind = "thing" if name in things else "stuff" if name in stuff else "-"
        lines.append(
            f"{name:<{width}}  {kind:<5}  {100 * v['pq']:6.2f}  {100 * v['sq']:6.2f}  "
            f"{100 * v['rq']:6.2f}  {100 * v['iou']:6.2f}"
        )
    lines.append(rule)
    for label, pq, sq, rq in (
        ("things", res.pq_th, res.sq_th, res.rq_th),
        ("stuff", res.pq_st, res.sq_st, res.rq_st),
        ("all", res.pq, res.sq, res.rq),
    ):
        lines.append(
            f"{label:<{width}}  {'':<5}  {100 * pq:6.2f}  {100 * sq:6.2f}  {100 * rq:6.2f}")
    lines.append(rule)
    lines.append(
        f"PQ-dagger {100 * res.pq_dagger:.2f}  mIoU {100 * res.miou:.2f}  "
        f"({res.num_frames} frames, {res.num_points} points, {res.num_ignored_points} ignored)"
    )
    return "\n".join(lines)
