"""Path templates of the dataset layout (DESIGN §5), root-relative.

One place for every name, so a writer and a reader cannot disagree.
"""

from __future__ import annotations

OBJECTS_DIR = "objects"
#: Catalogue and error parts are named by the sha256 of their bytes: two writers can never pick
#: the same name for different content, and the same content twice is one file.
OBJECTS_PART = "objects/objects-{digest}.parquet"
MESH_CACHE = "cache/meshes/{object_id}.npz"
COACD_CACHE = "cache/coacd/{object_id}-{params_digest}.npz"
ROUND_DIR = "rounds/round-{round:04d}"
#: A round grows in parts (``schemas.manifest.RoundPart``); each part has its own shards.
SHARD = "rounds/round-{round:04d}/part-{part:04d}-shard-{shard:05d}-of-{shards:05d}.parquet"
MANIFEST = "rounds/round-{round:04d}/_manifest.json"
#: The lease of the driver that is labelling a round (``workers.lease``).
ROUND_LEASE = "rounds/round-{round:04d}/_lease.json"
ERRORS_DIR = "errors/{scope}"
ERRORS_PART = "errors/{scope}/errors-{digest}.parquet"
#: The quarantine of one shard: written by the shard's worker just before the shard itself.
SHARD_ERRORS = "errors/round-{round:04d}/part-{part:04d}-shard-{shard:05d}-of-{shards:05d}.parquet"
MCAP = "mcap/round-{round:04d}/{grasp_id}.mcap"
MCAP_DIR = "mcap/round-{round:04d}"
REPORT = "reports/round-{round:04d}.json"
#: The round's report for people (``ugg-pipeline report``): one self-contained HTML page.
REPORT_HTML = "reports/round-{round:04d}.html"
CHECKPOINTS = "checkpoints/{kind}"
#: Rows the discriminator ``refresh --retrain-disc-after`` last trained had seen.
REFRESH_DISC_MARKER = "checkpoints/disc/refresh/trained_rows.json"
ROUNDS_DIR = "rounds"
#: Immutable dataset versions (``schemas.dataset_version``), written only by the holder of ``REFRESH_LEASE``.
VERSIONS_DIR = "versions"
VERSION = "versions/v{version:04d}.json"
#: The lease of the one process that may refresh, compact or version a root at a time.
REFRESH_LEASE = "_refresh.lease.json"
#: Shards merged by ``dataset compact``, named by the digest of their bytes.
COMPACT_SHARD = "rounds/round-{round:04d}/compact-{digest}.parquet"

#: A generate → label → train loop (``ugg-pipeline loop --name NAME``): its manifest, its driver's lease,
#: and per dataset round its checkpoints (``kind`` disc or gen) and reports.
LOOP_DIR = "loops/{name}"
LOOP_MANIFEST = "loops/{name}/_loop.json"
LOOP_LEASE = "loops/{name}/_lease.json"
LOOP_CHECKPOINT = "loops/{name}/round-{round:04d}/{kind}"
LOOP_ROUND_REPORT = "loops/{name}/round-{round:04d}/report.html"
LOOP_REPORT = "loops/{name}/report.html"
#: The numbers of a loop round's report step, beside its page.
LOOP_ROUND_SUMMARY = "loops/{name}/round-{round:04d}/summary.json"

#: An evaluation (``ugg-pipeline eval --name NAME``) labels into a root of its own, under ROOT, and
#: reports under ROOT's reports: ``EVAL_REPORT`` with ``kind`` json, md, png or html.
EVAL_ROOT = "evals/{name}"
EVAL_REPORT = "reports/eval-{name}/eval.{kind}"
#: Q1 of a round's candidates, keyed by grasp id, so a rerun does not compute it again.
Q1_CACHE = "metrics/q1-round-{round:04d}-{params}.parquet"

#: Error scope of the catalogue (``objects add``), beside the per-round scopes.
CATALOGUE_ERROR_SCOPE = "objects"


def round_scope(round_index: int) -> str:
    return f"round-{round_index:04d}"
