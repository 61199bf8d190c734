"""`lcps-eval`: PQ / mIoU of a checkpoint on shards, or of a nuScenes panoptic submission folder.

Examples::

    lcps-eval shards runs/a/best.pt shards/val --out metrics.json
    lcps-eval nuscenes --root /data/nuscenes --version v1.0-trainval --eval-set val --predictions out/
    lcps-eval semantickitti --root /data/kitti --sequences 08 --predictions kitti_pred/ --out metrics.json
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from cli.threads import THREADS_HELP, apply_threads, resolve_threads

app = typer.Typer(add_completion=False, no_args_is_help=True, help="Evaluate panoptic predictions (PQ, SQ, RQ, mIoU).")


def _fail(exc: BaseException) -> None:
    typer.echo(f"lcps-eval: error: {exc}", err=True)
    raise typer.Exit(code=1)


def _report(result, out: Optional[Path]) -> None:
    from lcps_model.metrics import format_table

    typer.echo(format_table(result))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result.to_json_dict(), indent=2, sort_keys=True) + "\n")
        typer.echo(f"metrics written to {out}", err=True)


@app.command()
def shards(
    checkpoint: Path = typer.Argument(..., help="checkpoint written by lcps-train (last.pt / best.pt)."),
    folder: Path = typer.Argument(..., help="labelled shard folder to evaluate on."),
    out: Optional[Path] = typer.Option(None, "--out", help="write metrics.json here."),
    device: str = typer.Option("auto", help="auto | cpu | cuda | cuda:N."),
    batch_size: int = typer.Option(2, "--batch-size", min=1, help="frames per forward pass."),
    workers: int = typer.Option(0, min=0, help="DataLoader workers."),
    threads: Optional[int] = typer.Option(None, "--threads", help=THREADS_HELP),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, help="evaluate the first N frames only."),
    progress: bool = typer.Option(True, help="progress bar on stderr."),
) -> None:
    """Run a checkpoint over a shard folder, post-process, and print the per-class PQ table."""
    from lcps_model.data import ShardDataset
    from lcps_model.evaluate import evaluate_dataset
    from lcps_model.train.checkpoint import load_model
    from lcps_model.train.config import TrainConfig
    from lcps_model.train.distributed import resolve_device

    try:
        apply_threads(resolve_threads(threads, workers))
        dev = resolve_device(device)
        net, state = load_model(checkpoint, dev)
        dataset = ShardDataset(folder, load_images=net.cfg.uses_images)
        if dataset.manifest.classes["names"] != state["classes"]["names"]:
            raise ValueError(f"{folder}: class names differ from those {checkpoint} was trained on "
                             f"({len(state['classes']['names'])} classes).")
        post = TrainConfig.from_dict(state["train_config"]).postprocess
        result = evaluate_dataset(net, dataset, dev, post, batch_size, workers, max_frames, progress)
    except (ValueError, OSError) as exc:
        _fail(exc)
    _report(result, out)


@app.command()
def nuscenes(
    root: Path = typer.Option(..., help="nuScenes root (holds <version>/, samples/, panoptic/)."),
    version: str = typer.Option(..., help="version folder, e.g. v1.0-trainval."),
    eval_set: str = typer.Option(..., "--eval-set", help="official split whose scenes are evaluated, e.g. val."),
    predictions: Path = typer.Option(..., help="submission folder: panoptic/<eval_set>/<lidar_token>_panoptic.npz."),
    out: Optional[Path] = typer.Option(None, "--out", help="write metrics.json here."),
    min_points: int = typer.Option(15, "--min-points", min=0, help="segments below this size are not FP / FN."),
    threads: Optional[int] = typer.Option(None, "--threads", help=THREADS_HELP),
    progress: bool = typer.Option(True, help="progress bar on stderr."),
) -> None:
    """Evaluate a nuScenes panoptic submission folder against the dataset's panoptic ground truth."""
    from tqdm import tqdm

    from lcps_model.data.labels import LabelMapper
    from lcps_model.evaluate import read_panoptic_submission
    from lcps_model.metrics import PanopticEvaluator
    from lcps_prep.nuscenes.reader import NuScenesReader
    from schemas.classes import nuscenes_class_info

    try:
        apply_threads(resolve_threads(threads), torch=False)
        pred_dir = predictions / "panoptic" / eval_set
        if not pred_dir.is_dir():
            raise FileNotFoundError(f"{pred_dir}: no prediction folder; expected "
                                    f"<predictions>/panoptic/{eval_set}/<lidar_token>_panoptic.npz files.")
        meta = predictions / eval_set / "submission.json"
        if not meta.is_file() or "meta" not in json.loads(meta.read_text()):
            raise FileNotFoundError(f"{meta}: missing or without a 'meta' block; the benchmark needs it "
                                    f"(see SPEC §9 for its content).")
        reader = NuScenesReader(root, version)
        if not reader.has_panoptic:
            raise FileNotFoundError(f"{root / version}: no panoptic.json; ground truth is needed (not v1.0-test).")
        classes = nuscenes_class_info()
        mapper = LabelMapper.from_classes(classes)
        evaluator = PanopticEvaluator.from_class_info(classes, min_points=min_points)
        refs = reader.keyframes(reader.select_scenes(split=eval_set))
        for ref in tqdm(refs, desc="eval", unit="frame", disable=not progress):
            frame = reader.load_frame(ref.lidar_token)
            gt_sem, gt_inst = mapper.map_nuscenes(frame.panoptic, None, ref.lidar_token)
            sem, inst = read_panoptic_submission(pred_dir / f"{ref.lidar_token}_panoptic.npz", len(frame.points),
                                                 len(classes["names"]))
            evaluator.update(sem, inst, gt_sem, gt_inst)
        result = evaluator.compute()
    except (ValueError, OSError) as exc:
        _fail(exc)
    _report(result, out)


@app.command()
def semantickitti(
    root: Path = typer.Option(..., help="SemanticKITTI root (holds sequences/XX/velodyne and labels)."),
    sequences: list[str] = typer.Option(["08"], help="sequences to evaluate (repeat or comma-separate); default 08 (val)."),
    predictions: Path = typer.Option(..., help="prediction root: sequences/XX/predictions/NNNNNN.label (uint32)."),
    out: Optional[Path] = typer.Option(None, "--out", help="write metrics.json here."),
    min_points: int = typer.Option(50, "--min-points", min=0, help="segments below this size are not FP / FN."),
    threads: Optional[int] = typer.Option(None, "--threads", help=THREADS_HELP),
    progress: bool = typer.Option(True, help="progress bar on stderr."),
) -> None:
    """Evaluate SemanticKITTI prediction files against the dataset labels (learning map, 19 classes + ignore)."""
    from tqdm import tqdm

    from lcps_model.export.semantickitti import kitti_eval_labels, learning_lut, read_kitti_label_file, split_token
    from lcps_model.metrics import PanopticEvaluator
    from lcps_prep.semantickitti import SemanticKittiReader, read_labels, read_scan, sequence_name
    from schemas.classes import semantickitti_class_info

    try:
        apply_threads(resolve_threads(threads), torch=False)
        reader = SemanticKittiReader(root)
        names = [sequence_name(s) for v in sequences for s in v.split(",") if s.strip()]
        refs = reader.keyframes(reader.select_scenes(scenes=names))
        unlabelled = [s for s in names if not reader.has_labels(s)]
        if unlabelled:
            raise FileNotFoundError(f"{reader.sequences_dir}: sequences {unlabelled} have no labels/ folder; "
                                    f"ground truth is needed (test sequences 11-21 have none).")
        classes = semantickitti_class_info()
        lut = learning_lut(classes)
        evaluator = PanopticEvaluator.from_class_info(classes, min_points=min_points)
        for ref in tqdm(refs, desc="eval", unit="scan", disable=not progress):
            seq, scan = split_token(ref.lidar_token)
            folder = reader.sequences_dir / seq
            num_points = len(read_scan(folder / "velodyne" / f"{scan}.bin"))
            gt_sem, gt_inst = kitti_eval_labels(read_labels(folder / "labels" / f"{scan}.label", num_points), lut,
                                                str(folder / "labels" / f"{scan}.label"))
            pred_path = predictions / "sequences" / seq / "predictions" / f"{scan}.label"
            sem, inst = kitti_eval_labels(read_kitti_label_file(pred_path, num_points), lut, str(pred_path))
            evaluator.update(sem, inst, gt_sem, gt_inst)
        result = evaluator.compute()
    except (ValueError, OSError) as exc:
        _fail(exc)
    _report(result, out)


def main() -> None:
    """Console-script entry point (pyproject: lcps-eval = "cli.eval:main")."""
    app()


if __name__ == "__main__":
    main()
