"""A PEFT-layout adapter written by an independent writer (numpy + json + struct, no FLARE code)
loads through FLARE's reader: `$FLARE_BIN/flare_adapter_inspect DIR` prints each module's shapes and
the checksum of its factors, which must match what this script wrote."""

import json
import os
import struct
import subprocess

import numpy as np


def write_safetensors(path, tensors, metadata=None):
    header = {}
    offset = 0
    blobs = []
    for name in sorted(tensors):
        arr = np.ascontiguousarray(tensors[name], dtype="<f4")
        blob = arr.tobytes()
        header[name] = {"dtype": "F32", "shape": list(arr.shape), "data_offsets": [offset, offset + len(blob)]}
        offset += len(blob)
        blobs.append(blob)
    if metadata:
        header["__metadata__"] = metadata
    text = json.dumps(header).encode()
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)))
        f.write(text)
        for b in blobs:
            f.write(b)


def test_independent_peft_adapter_loads(tmp_path):
    rng = np.random.default_rng(0)
    r = 4
    shapes = {"trunk.fc0": (64, 32), "head.out": (70, 64)}  # (out, in)
    tensors = {}
    for module, (out_dim, in_dim) in shapes.items():
        tensors[f"base_model.model.{module}.lora_A.weight"] = rng.standard_normal((r, in_dim))
        tensors[f"base_model.model.{module}.lora_B.weight"] = rng.standard_normal((out_dim, r))
    config = {"peft_type": "LORA", "r": r, "lora_alpha": 8, "lora_dropout": 0.05,
              "target_modules": ["fc0", "out"], "bias": "none", "fan_in_fan_out": False,
              "task_type": None, "base_model_name_or_path": "flare-vla-lowdim"}
    (tmp_path / "adapter_config.json").write_text(json.dumps(config))
    write_safetensors(tmp_path / "adapter_model.safetensors", tensors, {"format": "pt", "flare_task_id": "stack_d0"})

    out = subprocess.run([os.path.join(os.environ["FLARE_BIN"], "flare_adapter_inspect"), str(tmp_path)],
                         capture_output=True, text=True, check=True).stdout
    lines = dict(line.split(" ", 1) for line in out.strip().splitlines())
    assert lines["r"] == "4"
    assert float(lines["scaling"]) == 2.0
    assert lines["task_id"] == "stack_d0"
    for module, (out_dim, in_dim) in shapes.items():
        a = tensors[f"base_model.model.{module}.lora_A.weight"].astype(np.float32)
        b = tensors[f"base_model.model.{module}.lora_B.weight"].astype(np.float32)
        shape_a, shape_b, sum_a, sum_b = lines[module].split()
        assert shape_a == f"{r}x{in_dim}" and shape_b == f"{out_dim}x{r}"
        assert abs(float(sum_a) - float(np.abs(a).sum())) < 1e-3 * float(np.abs(a).sum())
        assert abs(float(sum_b) - float(np.abs(b).sum())) < 1e-3 * float(np.abs(b).sum())


def test_flare_written_adapter_is_plain_peft(tmp_path):
    """The reverse direction: FLARE writes, this script parses the raw bytes."""
    subprocess.run([os.path.join(os.environ["FLARE_BIN"], "flare_adapter_inspect"), "--write-sample", str(tmp_path)],
                   check=True)
    config = json.loads((tmp_path / "adapter_config.json").read_text())
    assert config["peft_type"] == "LORA" and config["r"] == 2 and config["lora_alpha"] == 4
    raw = (tmp_path / "adapter_model.safetensors").read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    a = header["base_model.model.trunk.fc0.lora_A.weight"]
    assert a["dtype"] == "F32" and a["shape"] == [2, 3]
    begin, end = a["data_offsets"]
    values = np.frombuffer(raw[8 + n + begin:8 + n + end], dtype="<f4")
    np.testing.assert_array_equal(values, np.arange(1, 7, dtype=np.float32))
