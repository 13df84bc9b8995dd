"""Reduced §5.2 and §5.3 analogues (2D), asserting the paper's two orderings."""

import numpy as np
import pytest

from hgp_ppl import load_trial
from hgp_ppl.data import splice
from hgp_ppl.errors import DataError
from hgp_ppl.experiments import combined_pose, occlusion
from hgp_ppl.pose import LEAF_BONES

# The paper's settings on every 3rd test frame, 2 seeds: training and search
# take seconds now, and with 15 frames and 1 seed the orderings were within
# the noise of one run (the §5.3 one flipped when the random streams changed).
REDUCED = {"test": "35_01:1:358:12", "seeds": 2, "progress": False}


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    import os

    old = os.environ.get("HGP_PPL_CACHE_DIR")
    os.environ["HGP_PPL_CACHE_DIR"] = str(tmp_path_factory.mktemp("cache"))
    yield
    if old is None:
        os.environ.pop("HGP_PPL_CACHE_DIR")
    else:
        os.environ["HGP_PPL_CACHE_DIR"] = old


def test_splice_replaces_the_named_channels_cycling(data_dir):
    walk = load_trial("35_01", range(1, 40, 4), skeleton="35", data_dir=data_dir)
    wave = load_trial("143_25", range(202, 210, 2), skeleton="35", data_dir=data_dir)  # 4 frames
    both = splice(walk, wave, LEAF_BONES["left_arm"])
    names = [n.split(".")[0] for n in walk.layout.channel_names]
    arm = np.array([n in LEAF_BONES["left_arm"] for n in names])
    np.testing.assert_array_equal(both.poses[:, ~arm], walk.poses[:, ~arm])
    np.testing.assert_array_equal(both.poses[:, arm], wave.poses[np.arange(len(walk)) % 4][:, arm])
    np.testing.assert_array_equal(both.root, walk.root)
    np.testing.assert_array_equal(both.frame_numbers, walk.frame_numbers)
    with pytest.raises(DataError, match="bones without channels"):
        splice(walk, wave, ("nosuchbone",))


@pytest.mark.slow
def test_combined_pose_hgplvm_beats_gpdm(cache, data_dir):
    r = combined_pose(data_dir=data_dir, **REDUCED)
    h, g = r["methods"]["hgplvm_apf"], r["methods"]["gpdm_apf"]
    assert h["optimistic_error_mm"] < g["optimistic_error_mm"]
    assert h["expected_error_mm"] < g["expected_error_mm"]
    assert "left_arm" in h["parts"] and np.isfinite(h["parts"]["left_arm"]["expected_error_mm"])
    assert "reprojection_error_mm" in h
    assert r["protocol"]["observed"] == ["lwrist", "rwrist", "lfoot", "rfoot", "lknee", "rknee", "head",
                                         "rshoulder", "pelvis"]


@pytest.mark.slow
def test_occlusion_stop_at_upper_body_keeps_the_right_arm_closer(cache, data_dir, tmp_path):
    r = occlusion(data_dir=data_dir, plots_dir=tmp_path, **REDUCED)
    stop, flat = r["methods"]["hgplvm_apf"], r["methods"]["hgplvm_apf_flat"]
    assert stop["parts"]["right_arm"]["expected_error_mm"] < flat["parts"]["right_arm"]["expected_error_mm"]
    knee = r["highlights"]["right knee 3D error where it is lost, expected pose (mm)"]
    assert set(knee) == {"hgplvm_apf", "hgplvm_apf_flat"} and all(np.isfinite(v) for v in knee.values())
    assert len(r["plots"]) == 2 and all((tmp_path / p.split("/")[-1]).is_file() for p in r["plots"])
