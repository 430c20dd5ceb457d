"""Checks with h5py that FLARE's datasets have the exact robomimic / MimicGen layout.

`check_robomimic_layout(path)` is the reusable check: it is applied here to the synthetic dataset
that `$FLARE_BIN/flare_write_sample_dataset` writes, and to any real dataset named by
`$FLARE_DATASET` (for example the output of `flare demos`).
"""

import json
import os
import subprocess

import h5py
import numpy as np
import pytest

POSE_KEYS = ("eef_pose", "target_pose")


def _decode(names):
    """Mask entries the way robomimic reads them."""
    return [n.decode("utf-8") if isinstance(n, bytes) else str(n) for n in np.array(names)]


def _check_pose_matrices(dset, n, what):
    assert dset.shape == (n, 4, 4), f"{what}: shape {dset.shape}"
    assert dset.dtype == np.float64, f"{what}: dtype {dset.dtype}"
    m = dset[()]
    np.testing.assert_array_equal(m[:, 3, :], np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), err_msg=what)
    rot = m[:, :3, :3]
    eye = np.einsum("nij,nkj->nik", rot, rot)
    np.testing.assert_allclose(eye, np.tile(np.eye(3), (n, 1, 1)), atol=1e-9, err_msg=f"{what}: not rotations")


def check_robomimic_layout(path, require_datagen_info=True, require_flare_labels=True):
    """Asserts the robomimic/MimicGen layout of the HDF5 file at `path`; returns the demo names."""
    with h5py.File(path, "r") as f:
        assert "data" in f, "no data group"
        data = f["data"]

        # env_args: JSON with env_name, type, env_kwargs.
        env_args = json.loads(data.attrs["env_args"])
        assert isinstance(env_args["env_name"], str) and env_args["env_name"]
        assert env_args["type"] == 1
        assert isinstance(env_args["env_kwargs"], dict)

        demos = sorted((k for k in data.keys() if k.startswith("demo_")), key=lambda k: int(k[5:]))
        assert demos, "no demos"
        assert demos == [f"demo_{i}" for i in range(len(demos))], f"demo names not contiguous: {demos}"

        total = 0
        for name in demos:
            demo = data[name]
            n = int(demo.attrs["num_samples"])
            assert n >= 1, name
            total += n
            model = demo.attrs["model_file"]
            assert isinstance(model, str) and "<mujoco" in model, f"{name}: model_file is not MJCF"

            # Transitions.
            assert demo["actions"].shape == (n, 7) and demo["actions"].dtype == np.float64, name
            actions = demo["actions"][()]
            assert np.all(np.isfinite(actions)) and np.all(np.abs(actions) <= 1.0), f"{name}: actions outside [-1, 1]"
            states = demo["states"]
            assert states.ndim == 2 and states.shape[0] == n and states.shape[1] >= 1, f"{name}: states {states.shape}"
            assert states.dtype == np.float64, name
            assert np.all(np.diff(states[:, 0]) > 0), f"{name}: states[:, 0] (time) does not increase"
            assert demo["rewards"].shape == (n,) and demo["rewards"].dtype == np.float64, name
            assert demo["dones"].shape == (n,) and demo["dones"].dtype == np.int64, name
            assert set(np.unique(demo["dones"][()])) <= {0, 1}, name

            # Observations: the same keys in obs and next_obs, next_obs[t] == obs[t + 1].
            obs, next_obs = demo["obs"], demo["next_obs"]
            assert set(obs.keys()) == set(next_obs.keys()), f"{name}: obs and next_obs keys differ"
            assert len(obs.keys()) > 0, f"{name}: no observations"
            for key in obs.keys():
                o, no = obs[key], next_obs[key]
                what = f"{name}/obs/{key}"
                assert o.shape == no.shape and o.dtype == no.dtype, what
                if key.endswith("_image"):
                    assert o.ndim == 4 and o.shape[0] == n and o.shape[3] == 3, f"{what}: shape {o.shape}"
                    assert o.dtype == np.uint8, f"{what}: dtype {o.dtype}"
                    assert o.compression == "gzip" and o.chunks is not None, f"{what}: not gzip-chunked"
                else:
                    assert o.ndim == 2 and o.shape[0] == n and o.shape[1] >= 1, f"{what}: shape {o.shape}"
                    assert o.dtype == np.float64, f"{what}: dtype {o.dtype}"
                np.testing.assert_array_equal(no[:-1], o[1:], err_msg=f"{what}: next_obs is not obs shifted")

            # MimicGen's datagen_info.
            if require_datagen_info or "datagen_info" in demo:
                dg = demo["datagen_info"]
                for key in POSE_KEYS:
                    _check_pose_matrices(dg[key], n, f"{name}/datagen_info/{key}")
                assert dg["gripper_action"].shape == (n, 1) and dg["gripper_action"].dtype == np.float64, name
                assert len(dg["object_poses"].keys()) > 0, f"{name}: no object poses"
                for obj in dg["object_poses"].keys():
                    _check_pose_matrices(dg["object_poses"][obj], n, f"{name}/datagen_info/object_poses/{obj}")
                assert len(dg["subtask_term_signals"].keys()) > 0, f"{name}: no subtask_term_signals"
                for sig in dg["subtask_term_signals"].keys():
                    s = dg["subtask_term_signals"][sig]
                    assert s.shape == (n,) and s.dtype == np.int64, f"{name}/subtask_term_signals/{sig}"

            # FLARE's labels.
            if require_flare_labels:
                kind, mask = demo["segment_kind"], demo["train_mask"]
                assert kind.shape == (n,) and kind.dtype == np.int64, name
                assert set(np.unique(kind[()])) <= {0, 1, 2}, f"{name}: segment_kind values"
                assert mask.shape == (n,) and mask.dtype == np.int64, name
                assert set(np.unique(mask[()])) <= {0, 1}, f"{name}: train_mask values"
            if "src_demo_inds" in demo:
                assert demo["src_demo_inds"].ndim == 1 and demo["src_demo_inds"].dtype == np.int64, name

        assert int(data.attrs["total"]) == total, f"total {data.attrs['total']} != sum of num_samples {total}"

        # mask/train and mask/valid partition the demos.
        train = _decode(f["mask/train"][()])
        valid = _decode(f["mask/valid"][()])
        assert not set(train) & set(valid), "train and valid overlap"
        assert sorted(train + valid, key=lambda k: int(k[5:])) == demos, "masks do not cover the demos"
        return demos


@pytest.fixture(scope="module")
def sample_dataset(tmp_path_factory):
    flare_bin = os.environ.get("FLARE_BIN")
    if not flare_bin:
        pytest.skip("FLARE_BIN is not set (ctest sets it to the build's bin directory)")
    path = tmp_path_factory.mktemp("dataset") / "sample.hdf5"
    subprocess.run([os.path.join(flare_bin, "flare_write_sample_dataset"), str(path)], check=True)
    return path


def test_sample_dataset_has_robomimic_layout(sample_dataset):
    assert check_robomimic_layout(sample_dataset) == ["demo_0", "demo_1"]


def test_sample_dataset_values(sample_dataset):
    # flare_write_sample_dataset: demo i has 10 + 3 i steps, 32x24 images, 19-wide states.
    with h5py.File(sample_dataset, "r") as f:
        data = f["data"]
        assert data.attrs["total"] == 10 + 13
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == "Coffee_D0"
        assert env_args["env_kwargs"]["robots"] == ["Panda"]
        assert data.attrs["task_id"] == "coffee_d0"
        demo = data["demo_1"]
        assert demo.attrs["num_samples"] == 13
        assert demo["states"].shape == (13, 19)
        assert demo["obs/agentview_image"].shape == (13, 24, 32, 3)
        assert demo["next_obs/robot0_eye_in_hand_image"].shape == (13, 24, 32, 3)
        assert demo["obs/robot0_eef_pos"].shape == (13, 3)
        assert demo["obs/robot0_eef_quat"].shape == (13, 4)
        assert demo["obs/object"].shape == (13, 14)
        assert sorted(demo["datagen_info/object_poses"].keys()) == ["coffee_machine", "mug"]
        assert list(demo["datagen_info/subtask_term_signals"].keys()) == ["grasp"]
        np.testing.assert_array_equal(demo["dones"][()], [0] * 12 + [1])
        np.testing.assert_array_equal(demo["src_demo_inds"][()], [3, 1])
        assert [s.decode() for s in demo["src_demo_labels"][()]] == ["demo_3", "demo_1"]
        assert _decode(f["mask/train"][()]) == ["demo_0", "demo_1"]
        assert f["mask/valid"].shape == (0,)


@pytest.mark.skipif(not os.environ.get("FLARE_DATASET"), reason="FLARE_DATASET (a real dataset path) is not set")
def test_real_dataset_has_robomimic_layout():
    check_robomimic_layout(os.environ["FLARE_DATASET"])
