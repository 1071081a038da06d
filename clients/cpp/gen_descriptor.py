"""Write dm_env_rpc's protocol as a FileDescriptorSet, for protoc to generate clients from.

The ``dm-env-rpc`` wheel ships the compiled Python modules, not the ``.proto`` files. Each module's
``DESCRIPTOR`` holds the whole file, so the set of ``dm_env_rpc/v1/dm_env_rpc.proto`` and its imports
(``google/protobuf/any.proto``, ``google/rpc/status.proto``) is exactly what ``protoc --descriptor_set_in``
needs to generate C++, Java or any other language's messages and gRPC stubs.

    python gen_descriptor.py OUT.pb
"""

from __future__ import annotations

import sys
from pathlib import Path

from dm_env_rpc.v1 import dm_env_rpc_pb2
from google.protobuf import descriptor_pb2


def descriptor_set() -> descriptor_pb2.FileDescriptorSet:
    """The protocol's file and its imports, dependencies first (the order protoc expects)."""
    files: dict[str, descriptor_pb2.FileDescriptorProto] = {}

    def add(file_descriptor) -> None:
        if file_descriptor.name in files:
            return
        for dependency in file_descriptor.dependencies:
            add(dependency)
        proto = descriptor_pb2.FileDescriptorProto()
        file_descriptor.CopyToProto(proto)
        files[file_descriptor.name] = proto

    add(dm_env_rpc_pb2.DESCRIPTOR)
    return descriptor_pb2.FileDescriptorSet(file=list(files.values()))


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        sys.stderr.write(f"usage: {argv[0]} OUT.pb\n")
        return 2
    out = Path(argv[1])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(descriptor_set().SerializeToString(deterministic=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
