"""`lcps-predict`: run a checkpoint over a shard folder and write benchmark submission files (+ pictures).

Examples::

    lcps-predict runs/a/best.pt shards/val --out submission/                 # nuScenes, eval set = shard split
    lcps-predict runs/a/best.pt shards/test --out submission/ --eval-set test --render 4
    lcps-predict runs/k/best.pt shards/kitti08 --out kitti_pred/ --format semantickitti
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cli.threads import THREADS_HELP, apply_threads, resolve_threads

app = typer.Typer(add_completion=False, help="Predict shards with a checkpoint; write nuScenes / SemanticKITTI files.")


def _fail(exc: BaseException) -> None:
    typer.echo(f"lcps-predict: error: {exc}", err=True)
    raise typer.Exit(code=1)


@app.command()
def predict(
    checkpoint: Path = typer.Argument(..., help="checkpoint written by lcps-train (last.pt / best.pt)."),
    shards: Path = typer.Argument(..., help="shard folder to predict (written by lcps-prep; labels optional)."),
    out: Path = typer.Option(..., "--out", help="output root of the submission files."),
    fmt: Optional[str] = typer.Option(None, "--format", help="nuscenes | semantickitti; default the shards' dataset."),
    eval_set: Optional[str] = typer.Option(None, "--eval-set", help="nuScenes eval set folder (val, test, mini_val); default the shards' split."),
    batch_size: int = typer.Option(1, "--batch-size", min=1, help="frames per forward pass (files do not depend on it)."),
    device: str = typer.Option("auto", help="auto | cpu | cuda | cuda:N."),
    workers: int = typer.Option(0, min=0, help="DataLoader workers."),
    threads: Optional[int] = typer.Option(None, "--threads", help=THREADS_HELP),
    render: int = typer.Option(0, "--render", min=0, help="also write BEV and camera PNGs of the first N frames into OUT/render."),
    meta_task: bool = typer.Option(True, "--meta-task/--no-meta-task",
                                   help="nuScenes submission.json carries meta.task (panoptic); --no-meta-task for a lidarseg upload."),
    progress: bool = typer.Option(True, help="progress bar on stderr."),
) -> None:
    """Predict every frame (eval mode, no augmentation), post-process, write one file per frame."""
    from lcps_model.export.run import export_predictions
    from lcps_model.train.distributed import resolve_device

    try:
        apply_threads(resolve_threads(threads, workers))
        summary = export_predictions(checkpoint, shards, out, fmt=fmt, eval_set=eval_set, batch_size=batch_size,
                                     device=resolve_device(device), render=render, workers=workers,
                                     meta_task="segmentation" if meta_task else None, progress=progress)
    except (ValueError, OSError) as exc:
        _fail(exc)
    typer.echo(summary.format_text(), err=True)
    typer.echo(str(summary.out))


def main() -> None:
    """Console-script entry point (pyproject: lcps-predict = "cli.predict:main")."""
    app()


if __name__ == "__main__":
    main()
