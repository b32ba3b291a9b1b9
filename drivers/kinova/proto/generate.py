"""Regenerate ``kortex_pb2.py`` / ``kortex_pb2.pyi`` from ``kortex.proto`` with grpcio-tools' protoc.

Usage: ``python -m nbs_edge.drivers.kinova.proto.generate [OUT_DIR]`` (default: this folder). The output
is deterministic for a given grpcio-tools version; ``tests/kinova/test_proto_reproducible.py`` checks it.
"""

from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path

HERE = Path(__file__).resolve().parent
PROTO = "kortex.proto"


def generate(out_dir: Path = HERE) -> list[Path]:
    """Compile kortex.proto into out_dir; returns the generated files. Raises RuntimeError on failure."""
    from grpc_tools import protoc

    out_dir.mkdir(parents=True, exist_ok=True)
    include = str(resources.files("grpc_tools").joinpath("_proto"))
    args = ["grpc_tools.protoc", f"-I{HERE}", f"-I{include}", f"--python_out={out_dir}", f"--pyi_out={out_dir}",
            str(HERE / PROTO)]
    rc = protoc.main(args)
    if rc != 0:
        raise RuntimeError(f"protoc failed on {HERE / PROTO} (exit {rc})")
    return [out_dir / "kortex_pb2.py", out_dir / "kortex_pb2.pyi"]


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
    for path in generate(target):
        print(path)
