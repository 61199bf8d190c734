"""`lcps-convert`: checkpoints from elsewhere into this toolkit's format.

Examples::

    lcps-convert official nusc_79.8.pt --dataset nuscenes --out runs/official/nusc.pt
    lcps-convert official kitti_61.6pq.pt --dataset semantickitti --out runs/official/kitti.pt
"""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(add_completion=False, help="Convert checkpoints into this toolkit's format.")


@app.callback()
def _root() -> None:
    """Convert checkpoints into this toolkit's format."""


@app.command()
def official(
    checkpoint: Path = typer.Argument(..., help="official LCPS checkpoint (github.com/zhangzw12319/lcps), e.g. "
                                      "nusc_79.8.pt; a raw state dict or one under 'state_dict' / 'model'."),
    dataset: str = typer.Option(..., "--dataset", help="nuscenes | semantickitti (the checkpoint's dataset)."),
    out: Path = typer.Option(..., "--out", help="converted checkpoint to write (for lcps-eval, lcps-predict, "
                             "lcps-train --init-from)."),
) -> None:
    """Map every tensor of a released LCPS checkpoint onto the official-compatible preset and save it."""
    from lcps_model.convert.official_checkpoint import convert_official_checkpoint

    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        report = convert_official_checkpoint(checkpoint, dataset, out)
    except (ValueError, OSError) as exc:
        typer.echo(f"lcps-convert: error: {exc}", err=True)
        raise typer.Exit(code=1)
    typer.echo(report.summary(), err=True)
    typer.echo(f"wrote {out} (preset {dataset}-official)")


def main() -> None:
    """Console-script entry point (pyproject: lcps-convert = "cli.convert:main")."""
    app()


if __name__ == "__main__":
    main()
