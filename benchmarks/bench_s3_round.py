"""A labelling round on an S3 root beside the same round on a local root (issue 31).

The S3 API server is moto's (``python -m moto.server``) on 127.0.0.1, in its own process, so the
numbers are what the pipeline's own storage calls cost (requests, bytes, Python and HTTP overhead)
without a real network's latency: on a real bucket add its per-request latency times the requests
counted here. The catalogue (with CoACD parts) is built once locally and copied to both roots, so
CoACD is not timed. Each pair runs the same ``label`` (same seed, same candidates) on the local
root and then on the S3 root; the server's access log gives the requests each round made, by
method, and the shards' sizes give the bytes per shard.

    python benchmarks/bench_s3_round.py
    python benchmarks/bench_s3_round.py --objects builtin:4 --candidates 16 --shards 4 --pairs 3
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHECKOUT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(CHECKOUT))

ENV = {"AWS_ACCESS_KEY_ID": "bench", "AWS_SECRET_ACCESS_KEY": "bench", "AWS_DEFAULT_REGION": "us-east-1",
       "AWS_EC2_METADATA_DISABLED": "true"}
REQUEST = re.compile(r'"(GET|PUT|POST|HEAD|DELETE) ([^ ]+) HTTP')


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(*args: str) -> float:
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pipeline.cli", "--quiet", *args], check=True, cwd=tempfile.gettempdir(),
                   env={**os.environ, **ENV, "PYTHONPATH": str(CHECKOUT)}, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", default="builtin:2")
    parser.add_argument("--candidates", type=int, default=16)
    parser.add_argument("--shards", type=int, default=4)
    parser.add_argument("--generator", default="seed:iterations=30,batch_size=8")
    parser.add_argument("--pairs", type=int, default=2)
    args = parser.parse_args()
    os.environ.update(ENV)

    import boto3
    import pyarrow.fs as pafs

    from workers.storage import Root

    work = Path(tempfile.mkdtemp(prefix="ugg-bench-s3-"))
    port = _free_port()
    log_path = work / "moto.log"
    server = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                              stdout=subprocess.DEVNULL, stderr=open(log_path, "w"), start_new_session=True)
    try:
        client = boto3.client("s3", endpoint_url=f"http://127.0.0.1:{port}")
        deadline = time.monotonic() + 60
        while True:
            try:
                client.list_buckets()
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        catalogue = work / "catalogue"
        cli("objects", "add", args.objects, "--root", str(catalogue), "--scales", "0.1", "--executor", "inline")
        label = ["--objects", args.objects, "--scales", "0.1", "--candidates-per-object", str(args.candidates),
                 "--generator", args.generator, "--shards", str(args.shards), "--executor", "inline"]
        rows = []
        for pair in range(args.pairs):
            for kind in ("local", "s3"):
                if kind == "local":
                    uri = str(work / f"local-{pair}")
                    pafs.copy_files(str(catalogue), uri)
                else:
                    bucket = f"bench-{pair}"
                    client.create_bucket(Bucket=bucket)
                    uri = f"s3://{bucket}/r?endpoint_override=127.0.0.1:{port}&scheme=http"
                    target = Root.open(uri)
                    pafs.copy_files(str(catalogue), target.base, destination_filesystem=target.fs)
                mark = log_path.stat().st_size
                wall = cli("label", "--root", uri, *label)
                with open(log_path) as log:
                    log.seek(mark)
                    methods = collections.Counter(m.group(1) for m in REQUEST.finditer(log.read()))
                root = Root.open(uri)
                report = json.loads(root.read_bytes("reports/round-0000.json"))
                shards = root.list("rounds/round-0000", ".parquet")
                shard_bytes = sum(root.size(p) for p in shards) / len(shards)
                rows.append({"pair": pair, "root": kind, "rows": report["rows"], "wall_s": wall,
                             "simulate_wall_s": report["simulate_wall_s"],
                             "rows_per_s": report["rows"] / report["simulate_wall_s"],
                             "requests_per_shard": {k: v / len(shards) for k, v in sorted(methods.items())},
                             "shard_kib": shard_bytes / 1024})
                print(json.dumps(rows[-1]), flush=True)
    finally:
        os.killpg(server.pid, 15)
        server.wait(10)
        shutil.rmtree(work, ignore_errors=True)
    for kind in ("local", "s3"):
        mine = [r for r in rows if r["root"] == kind]
        print(f"{kind}: rows/s (sample+simulate+write) {[round(r['rows_per_s'], 2) for r in mine]}, "
              f"command wall s {[round(r['wall_s'], 1) for r in mine]}")


if __name__ == "__main__":
    main()
