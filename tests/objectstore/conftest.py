"""An S3-compatible server for the object-store tests: moto's, on a free localhost port.

The tests skip (not fail) when moto, s3fs or flask are not installed (``pip install -e '.[test]'``
installs them). Credentials and the endpoint reach the code as storage options (the
``--storage-option`` flags); the AWS_* variables of the machine are cleared for the session, so
nothing can reach a real bucket.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Iterator
from dataclasses import dataclass

import pytest


@dataclass(frozen=True)
class S3Server:
    endpoint: str
    bucket: str
    options: dict[str, str]  # deltalake spelling, as given to --storage-option / Lake(storage_options=)

    def url(self, prefix: str) -> str:
        return f"s3://{self.bucket}/{prefix.strip('/')}"

    def cli(self) -> list[str]:
        """The --storage-option flags for these options."""
        return [a for k, v in self.options.items() for a in ("--storage-option", f"{k}={v}")]

    def env(self) -> dict[str, str]:
        """The same settings as environment variables."""
        return dict(self.options)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="session")
def s3_server() -> Iterator[S3Server]:
    pytest.importorskip("s3fs")
    pytest.importorskip("flask")
    pytest.importorskip("flask_cors")
    moto_server = pytest.importorskip("moto.server")

    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # the server logs every request at INFO
    mp = pytest.MonkeyPatch()
    for k in list(os.environ):
        if k.startswith("AWS_"):
            mp.delenv(k)
    mp.setenv("AWS_EC2_METADATA_DISABLED", "true")  # never ask an instance metadata service
    mp.setenv("AWS_CONFIG_FILE", os.devnull)
    mp.setenv("AWS_SHARED_CREDENTIALS_FILE", os.devnull)

    port = _free_port()
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    endpoint = f"http://127.0.0.1:{port}"
    options = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_REGION": "us-east-1",
               "AWS_ENDPOINT_URL": endpoint, "AWS_ALLOW_HTTP": "true"}
    import s3fs

    fs = s3fs.S3FileSystem(key="testing", secret="testing", endpoint_url=endpoint, skip_instance_cache=True)
    fs.mkdir("fleet-lakes")
    try:
        yield S3Server(endpoint, "fleet-lakes", options)
    finally:
        server.stop()
        mp.undo()
