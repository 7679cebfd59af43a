"""Builds the package with its gRPC modules generated from the repository's proto/ directory.

Nothing generated is committed: `pip install ./clients/python` (from a checkout) runs grpcio-tools
on proto/elbowroom/v1/elbowroom.proto and installs the result as `elbowroom.v1`.
"""

import pathlib

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = pathlib.Path(__file__).resolve().parent
PROTO_ROOT = HERE.parent.parent / "proto"
PROTO = PROTO_ROOT / "elbowroom" / "v1" / "elbowroom.proto"


class BuildWithStubs(build_py):
    """`build_py`, then `protoc` into the build tree's `elbowroom/v1/`."""

    def run(self):
        super().run()
        if not PROTO.is_file():
            raise SystemExit(
                f"{PROTO} not found: install the client from an elbowroom checkout "
                "(pip install ./clients/python)"
            )
        from importlib.resources import files

        from grpc_tools import protoc

        out = pathlib.Path(self.build_lib)
        include = str(files("grpc_tools") / "_proto")
        args = [
            "protoc",
            f"-I{PROTO_ROOT}",
            f"-I{include}",
            f"--python_out={out}",
            f"--pyi_out={out}",
            f"--grpc_python_out={out}",
            str(PROTO),
        ]
        if protoc.main(args) != 0:
            raise SystemExit(f"protoc failed on {PROTO}")
        init = out / "elbowroom" / "v1" / "__init__.py"
        if not init.exists():
            init.write_text('"""Messages and stubs generated from elbowroom.proto."""\n')


setup(cmdclass={"build_py": BuildWithStubs})
