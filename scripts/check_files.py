"""Shared by the oracle fixture scripts: the check files geoff3d writes, made by one of the
geoff3d-io examples into a temporary folder, and the hash that ties an oracle's answers to
their bytes."""

import contextlib
import hashlib
import pathlib
import subprocess
import tempfile


@contextlib.contextmanager
def check_files(example):
    """A temporary folder holding the files `cargo run --example EXAMPLE` writes."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            "cargo",
            "run",
            "--release",
            "-q",
            "-p",
            "geoff3d-io",
            "--example",
            example,
        ]
        subprocess.run(cmd + ["--", tmp], check=True)
        yield pathlib.Path(tmp)


def sha256(path):
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()
