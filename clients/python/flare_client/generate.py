"""Generates the Python gRPC stubs of proto/flare/v1 with protoc and Debian's grpc_python_plugin.

    python3 clients/python/flare_client/generate.py [--out DIR]   (the build runs this)

DIR defaults to $FLARE_CLIENT_GEN_DIR, else flare_client/gen next to this file (git-ignored). The
stubs are never committed: they follow the protos of the checkout they are generated from.
"""
import argparse
import os
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
PROTO_ROOT = os.path.normpath(os.path.join(HERE, "..", "..", "..", "proto"))
PROTOS = ("common", "sim", "policy", "arbiter", "orchestrator")
PLUGIN = "/usr/bin/grpc_python_plugin"


def default_dir():
    return os.environ.get("FLARE_CLIENT_GEN_DIR") or os.path.join(HERE, "gen")


def generate(out_dir=None, proto_root=PROTO_ROOT):
    """Writes flare/v1/*_pb2.py and *_pb2_grpc.py under out_dir (atomically: a temp dir, then a rename)."""
    out_dir = os.path.abspath(out_dir or default_dir())
    for tool in ("protoc", PLUGIN):
        if shutil.which(tool) is None:
            raise RuntimeError(f"{tool} not found: install protobuf-compiler and protobuf-compiler-grpc "
                               "(scripts/install-deps.sh)")
    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".gen-", dir=parent)
    try:
        files = [os.path.join("flare", "v1", f"{p}.proto") for p in PROTOS]
        r = subprocess.run(["protoc", "-I", proto_root, f"--python_out={tmp}", f"--grpc_out={tmp}",
                            f"--plugin=protoc-gen-grpc={PLUGIN}", *files], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"protoc failed on {proto_root}: {r.stderr.strip()}")
        for pkg in ("flare", os.path.join("flare", "v1")):
            open(os.path.join(tmp, pkg, "__init__.py"), "w").close()
        old = out_dir + ".old"
        if os.path.exists(out_dir):
            os.rename(out_dir, old)
        os.rename(tmp, out_dir)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="output directory (default: %(default)s -> FLARE_CLIENT_GEN_DIR "
                                                 "or flare_client/gen)")
    args = ap.parse_args(argv)
    print(generate(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
