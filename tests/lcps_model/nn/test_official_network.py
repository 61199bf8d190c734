"""The network computes what the official LCPS network computes (``../shared/official_lcps``).

Official-keyed weights from the fixture's closed-form recipe are converted with the library's
mapping table (``lcps_model.convert``) and loaded strictly into our model; the fixture's inputs then
give the official outputs and intermediates to the fixture's tolerance (1e-4 of the array's max):
point encoder, voxel features, backbone input (fused features given), image branch, the three
pooled BEV features, semantic logits, centre, offset and FOG maps, for both cases.
"""

import numpy as np
import pytest
import torch

from lcps_model.convert import OFFSET_ORIGIN_SHIFT, convert_official_state_dict
from lcps_model.nn.heads import column_max_pool
from lcps_model.nn.network import LCPSNet
from lcps_model.nn.voxelize import cylindrical_voxelize

from ..official_fixture import close, fixture_model_config, key_rows, load_case, recipe_state_dict, recipe_tensor


@pytest.mark.parametrize("case", ["nuscenes", "kitti"])
def test_recipe_reproduces_the_fixture_sums(case):
    for row in key_rows(case):
        shape = tuple(int(s) for s in row["shape"].strip("()").split(",") if s.strip())
        total = float(np.asarray(recipe_tensor(row["key"], shape), dtype=np.float64).sum())
        assert total == pytest.approx(float(row["recipe_sum_f64"]), rel=1e-12, abs=1e-12), row["key"]


@pytest.fixture(scope="module", params=["nuscenes", "kitti"])
def official_run(request):
    case = request.param
    arrays = load_case(case)
    net = LCPSNet(fixture_model_config(case, arrays)).eval()
    state, report = convert_official_state_dict(recipe_state_dict(case), net.state_dict())
    net.load_state_dict(state, strict=True)
    return case, arrays, net, report


def test_every_official_tensor_is_converted(official_run):
    case, _, _, report = official_run
    assert len(report.converted) == len(key_rows(case)) == 711
    assert len(report.dropped) == 1 and "in_proj_bias" in report.dropped[0]  # the inert key bias


@torch.no_grad()
def test_voxelisation_matches_the_official_indices(official_run):
    _, a, net, _ = official_run
    xyz = torch.from_numpy(a["xyz"])
    vox = cylindrical_voxelize(xyz, torch.from_numpy(a["intensity"]), torch.zeros(len(xyz), dtype=torch.int64),
                               net.cfg.grid)
    assert torch.equal(vox.grid_index, torch.from_numpy(a["point_grid_index"]))
    assert torch.equal(vox.voxel_indices, torch.from_numpy(a["voxel_coords"]))
    assert torch.equal(vox.point_voxel, torch.from_numpy(a["point_to_voxel"]))
    close(vox.point_features, a["point_features_9d"], "9-d point features")


@torch.no_grad()
def test_outputs_and_intermediates_match_the_official_network(official_run):
    case, a, net, _ = official_run
    point_voxel = torch.from_numpy(a["point_to_voxel"])
    voxels = cylindrical_voxelize(torch.from_numpy(a["xyz"]), torch.from_numpy(a["intensity"]),
                                  torch.zeros(len(point_voxel), dtype=torch.int64), net.cfg.grid)
    encoded = net.encoder(torch.from_numpy(a["point_features_9d"]), point_voxel, voxels.num_voxels)
    close(encoded.point_features, a["point_mlp_feature"], f"{case} point MLP")
    close(encoded.voxel_features, a["voxel_point_feature"], f"{case} voxel feature (theta_p)")

    images = torch.from_numpy(a["camera_images"][0]).permute(0, 3, 1, 2).contiguous()  # (Ncam, 3, 72, 128)
    close(net.fusion.image_branch(images), a["image_feature"], f"{case} image branch")

    backbone_in = net.compress(torch.from_numpy(a["voxel_fused_feature"]))
    close(backbone_in, a["voxel_backbone_input"], f"{case} backbone input")
    trunk = net.backbone.forward_trunk(backbone_in, voxels.voxel_indices, 1)
    for head, name in (("center", "heatmap"), ("offset", "offset"), ("fog", "instmap")):
        pooled = column_max_pool(getattr(net, f"{head}_decoder")(trunk))
        assert torch.equal(pooled.indices, torch.from_numpy(a[f"bev_pool_{name}_coords"]))
        close(pooled.features, a[f"bev_pool_{name}_feature"], f"{case} pooled BEV ({name})")
    out = net.predict(trunk, voxels)
    c = out.voxel_logits.shape[1]
    official_order = [*range(1, c), 0]  # official logit i = class i + 1, noise last
    close(out.voxel_logits[:, official_order], a["voxel_sem_logits"], f"{case} semantic logits")
    close(out.center, a["center"], f"{case} centre")
    close(out.offset - OFFSET_ORIGIN_SHIFT, a["offset"], f"{case} offset")
    close(out.fog, a["instmap"], f"{case} FOG")
    pred = out.voxel_logits[:, official_order].argmax(1)[point_voxel] + 1
    assert torch.equal(pred, torch.from_numpy(a["point_semantic_pred"]))


def official_part(official_key: str) -> str:
    """The official top-level part of a key: ``UNet`` or ``<generator|segmentor>.<module>``
    (e.g. ``cylinder_3d_spconv_seg.upBlock3_ins_heatmap``)."""
    parts = official_key.split(".")
    return "UNet" if parts[0] == "UNet" else ".".join(parts[:2])


def test_parameter_counts_per_official_part(official_run):
    case, _, net, _ = official_run
    ours = dict(net.state_dict())
    params = {k for k, _ in net.named_parameters()}
    from lcps_model.convert import official_key_rules
    official_counts: dict[str, int] = {}
    our_counts: dict[str, int] = {}
    for row in key_rows(case):
        key = row["key"]
        if key.endswith(("running_mean", "running_var", "num_batches_tracked")):
            continue
        part = official_part(key)
        official_counts[part] = official_counts.get(part, 0) + int(row["numel"])
        for target in official_key_rules(key).ours:
            if target is not None and target in params:
                our_counts[part] = our_counts.get(part, 0) + ours[target].numel()
    inert = {"cylinder_3d_generator.atten_fusion": 128}  # the attention's key bias (softmax cancels it)
    for part, n in official_counts.items():
        assert our_counts.get(part, 0) + inert.get(part, 0) == n, part
    assert sum(official_counts.values()) == {"nuscenes": 77_740_564, "kitti": 77_751_319}[case]


@torch.no_grad()
def test_official_post_processing_gives_the_official_panoptic_per_point(official_run):
    from lcps_model.infer.postprocess_official import official_centers, official_frame_panoptic

    case, a, net, _ = official_run
    voxels = cylindrical_voxelize(torch.from_numpy(a["xyz"]), torch.from_numpy(a["intensity"]),
                                  torch.zeros(len(a["xyz"]), dtype=torch.int64), net.cfg.grid)
    trunk = net.backbone.forward_trunk(net.compress(torch.from_numpy(a["voxel_fused_feature"])),
                                       voxels.voxel_indices, 1)
    out = net.predict(trunk, voxels)
    max_thing = max(net.cfg.thing_classes)
    for shift, centres, panoptic in ((0.0, "centers", "point_panoptic"),
                                     (float(a["pp_center_shift"]), "pp_shift_centers", "pp_shift_point_panoptic")):
        center = out.center[0, 0] + shift
        assert torch.equal(official_centers(center), torch.from_numpy(a[centres]))
        ours = official_frame_panoptic(out.voxel_logits, out.voxel_indices, out.point_voxel, center, out.offset[0],
                                       out.fog[0], max_thing)
        assert torch.equal(ours, torch.from_numpy(a[panoptic]).long()), f"{case} shift {shift}"
