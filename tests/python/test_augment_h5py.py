"""`flare augment` end to end on a MimicGen-format source written here with h5py alone (no FLARE
code involved in making it), and the generated dataset's layout checked with h5py."""
import json
import os
import subprocess

import h5py
import numpy as np
import pytest

FLARE = os.path.join(os.environ.get("FLARE_BIN", "build/bin"), "flare")

# Grip site pointing down, fingers closing along world y (x along x, y along -y, z along -z).
R_DOWN = np.diag([1.0, -1.0, -1.0])


def pose(p, R=np.eye(3)):
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def path(a, b, step_m=0.008):
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
    return [a + (b - a) * k / n for k in range(1, n + 1)]


def write_mimicgen_source(filename, n_demos=2):
    """A hand-made stack source in MimicGen's layout: pick cube A, put it on cube B."""
    with h5py.File(filename, "w") as f:
        data = f.create_group("data")
        total = 0
        for i in range(n_demos):
            a = np.array([0.0 + 0.02 * i, 0.0, 0.82])  # cube A centre
            b = np.array([0.10, 0.05 - 0.02 * i, 0.825])  # cube B centre
            targets, gripper, grasp = [], [], []

            def go(points, g, s):
                for p in points:
                    targets.append(pose(p, R_DOWN))
                    gripper.append(g)
                    grasp.append(s)

            start = np.array([-0.10, 0.0, 1.0])
            above_a = a + [0, 0, 0.10]
            go(path(start, above_a), -1.0, 0)
            go(path(above_a, a + [0, 0, 0.002]), -1.0, 0)
            go([a + [0, 0, 0.002]] * 3, 1.0, 0)
            go([a + [0, 0, 0.002]] * 5, 1.0, 1)
            lift = a + [0, 0, 0.13]
            go(path(a + [0, 0, 0.002], lift), 1.0, 1)
            above_b = b + [0, 0, 0.13]
            go(path(lift, above_b), 1.0, 1)
            place = b + [0, 0, 0.051]
            go(path(above_b, place), 1.0, 1)
            go([place] * 12, -1.0, 0)
            n = len(targets)
            tp = np.stack(targets)
            # Cube A rests until grasped, then rides 2 mm below the grip site; cube B never moves.
            held = np.array(grasp) > 0
            poses_a = np.stack([pose(tp[t][:3, 3] - [0, 0, 0.002]) if held[t] else pose(a) for t in range(n)])
            poses_b = np.stack([pose(b)] * n)
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = n
            g.create_dataset("actions", data=np.zeros((n, 7), np.float32))
            g.create_dataset("states", data=np.zeros((n, 10)))
            g.create_dataset("rewards", data=np.zeros(n))
            g.create_dataset("dones", data=np.zeros(n, np.int64))
            for key in ("obs", "next_obs"):
                g.create_dataset(f"{key}/robot0_eef_pos", data=tp[:, :3, 3].astype(np.float32))
            dg = g.create_group("datagen_info")
            dg.create_dataset("eef_pose", data=tp)
            dg.create_dataset("target_pose", data=tp)
            dg.create_dataset("gripper_action", data=np.array(gripper)[:, None])
            dg.create_dataset("object_poses/cubeA", data=poses_a)
            dg.create_dataset("object_poses/cubeB", data=poses_b)
            dg.create_dataset("subtask_term_signals/grasp", data=np.array(grasp, np.int64))
            total += n
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps({"env_name": "Stack_D0", "type": 1, "env_kwargs": {}})


def augment(*args):
    return subprocess.run([FLARE, "augment", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    d = tmp_path_factory.mktemp("augment")
    src = str(d / "mimicgen_src.hdf5")
    write_mimicgen_source(src)
    out = str(d / "gen.hdf5")
    r = augment("--src", src, "--out", out, "--n", "2", "--seed", "3", "--workers", "2",
                "--max-rot-deg", "30", "--max-trans-m", "0.2", "--max-attempts", "40", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "2 successes" in r.stdout, r.stdout
    return src, out, r.stdout


def test_foreign_source_generates_demos(generated):
    _, out, stdout = generated
    assert "generation efficiency" in stdout
    with h5py.File(out, "r") as f:
        assert sorted(f["data"].keys()) == ["demo_0", "demo_1"]


def test_output_layout(generated):
    _, out, _ = generated
    with h5py.File(out, "r") as f:
        data = f["data"]
        assert json.loads(data.attrs["env_args"])["env_name"] == "Stack_D0"
        assert data.attrs["task_id"] == "stack_d0"
        total = 0
        for name in data.keys():
            g = data[name]
            n = int(g.attrs["num_samples"])
            total += n
            assert g["actions"].shape == (n, 7)
            assert np.all(np.abs(g["actions"][:]) <= 1.0)
            assert g["states"].shape[0] == n
            assert g["rewards"][-1] == 1.0 and g["dones"][-1] == 1
            for key in ("eef_pose", "target_pose"):
                assert g["datagen_info"][key].shape == (n, 4, 4)
            assert g["datagen_info/gripper_action"].shape == (n, 1)
            assert g["datagen_info/object_poses/cubeA"].shape == (n, 4, 4)
            assert g["datagen_info/subtask_term_signals/grasp"].shape == (n,)
            kind, mask = g["segment_kind"][:], g["train_mask"][:]
            assert kind.shape == (n,) and mask.shape == (n,)
            assert set(np.unique(kind)) == {0, 1, 2}, "task, perturbation and bridging steps"
            assert np.array_equal(mask, (kind != 1).astype(mask.dtype)), "mask = not perturbation"
            assert kind[0] == 1, "the episode starts with the initial perturbation"
            assert g["src_demo_inds"].shape == (2,)
            assert set(g["src_demo_inds"][:]) <= {0, 1}
            assert g["obs/robot0_eef_pos"].shape == (n, 3)
            assert "agentview_image" not in g["obs"], "low_dim unless --images"
        assert data.attrs["total"] == total
        assert len(f["mask/train"][:]) + len(f["mask/valid"][:]) == 2


def test_generated_file_is_itself_a_source(generated, tmp_path):
    _, out, _ = generated
    r = augment("--src", out, "--attempts", "1", "--no-perturb", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "1 attempts" in r.stdout


def test_bad_inputs_are_refused(generated, tmp_path):
    src, out, _ = generated
    before = os.path.getmtime(out)
    r = augment("--src", src, "--out", out, "--n", "1")
    assert r.returncode != 0 and "ALREADY_EXISTS" in r.stderr
    assert os.path.getmtime(out) == before
    r = augment("--src", src, "--out", str(tmp_path / "x.hdf5"), "--task", "coffee_d0")
    assert r.returncode != 0 and "task mismatch" in r.stderr
    r = augment("--src", src, "--out", str(tmp_path / "x.hdf5"), "--max-rot-deg", "200")
    assert r.returncode != 0 and "outside (0, 180]" in r.stderr
    r = augment("--src", src, "--out", str(tmp_path / "x.hdf5"), "--max-trans-m", "0")
    assert r.returncode != 0 and "outside (0, 1]" in r.stderr
    empty = tmp_path / "empty.hdf5"
    empty.write_bytes(b"")
    r = augment("--src", str(empty), "--out", str(tmp_path / "x.hdf5"))
    assert r.returncode != 0 and "not an HDF5 file" in r.stderr
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(open(src, "rb").read()[:4000])
    r = augment("--src", str(truncated), "--out", str(tmp_path / "x.hdf5"))
    assert r.returncode != 0 and "DATA_LOSS" in r.stderr
    with h5py.File(tmp_path / "nodg.hdf5", "w") as f:
        f.copy(h5py.File(src, "r")["data"], "data")
        del f["data/demo_0/datagen_info"]
    r = augment("--src", str(tmp_path / "nodg.hdf5"), "--out", str(tmp_path / "x.hdf5"))
    assert r.returncode != 0 and "no datagen_info" in r.stderr
    assert not (tmp_path / "x.hdf5").exists()
    assert not [p for p in os.listdir(tmp_path) if p.startswith("x.hdf5")], "no temporary file left"
