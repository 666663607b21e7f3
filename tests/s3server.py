"""A real S3 API server on loopback for tests: moto's ``ThreadedMotoServer`` (HTTP, in this process).

:func:`s3_server` starts one on 127.0.0.1 on a free port with dummy credentials in the environment
(the AWS SDK inside pyarrow, boto3 and every CLI subprocess read them there, so no test writes a
credential anywhere) and the instance-metadata lookup switched off (no network beyond loopback).
"""

from __future__ import annotations

import contextlib
import socket
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

#: The environment every S3 test runs under: dummy credentials for moto, no EC2 metadata lookups.
S3_ENV = {
    "AWS_ACCESS_KEY_ID": "ugg-test-access-key",
    "AWS_SECRET_ACCESS_KEY": "ugg-test-secret-key",
    "AWS_DEFAULT_REGION": "us-east-1",
    "AWS_REGION": "us-east-1",
    "AWS_EC2_METADATA_DISABLED": "true",
}


@dataclass(frozen=True)
class S3Server:
    port: int

    @property
    def endpoint(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def uri(self, bucket: str, path: str = "") -> str:
        """A pyarrow URI of ``bucket/path`` on this server."""
        return f"s3://{bucket}/{path.strip('/')}?endpoint_override=127.0.0.1:{self.port}&scheme=http"

    def client(self):
        import boto3

        return boto3.session.Session().client("s3", endpoint_url=self.endpoint, region_name="us-east-1")

    def new_bucket(self) -> str:
        name = f"ugg-{uuid.uuid4().hex[:12]}"
        self.client().create_bucket(Bucket=name)
        return name

    def keys(self, bucket: str) -> list[str]:
        """Every object key in ``bucket``, sorted."""
        keys = []
        for page in self.client().get_paginator("list_objects_v2").paginate(Bucket=bucket):
            keys.extend(item["Key"] for item in page.get("Contents", []))
        return sorted(keys)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def s3_server() -> Iterator[S3Server]:
    from moto.server import ThreadedMotoServer

    with pytest.MonkeyPatch.context() as patch:
        for key, value in S3_ENV.items():
            patch.setenv(key, value)
        for key in ("AWS_PROFILE", "AWS_SESSION_TOKEN", "AWS_ENDPOINT_URL", "AWS_ENDPOINT_URL_S3"):
            patch.delenv(key, raising=False)
        port = _free_port()
        server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
        server.start()
        try:
            yield S3Server(port)
        finally:
            server.stop()
