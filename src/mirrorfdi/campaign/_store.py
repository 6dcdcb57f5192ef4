"""Monte-Carlo campaigns that survive being stopped.

A campaign is a fixed list of runs, split into chunks of consecutive run ids. Each chunk's
rows are written as one Parquet file when the chunk finishes, atomically (written beside
its final name, then renamed), so a campaign killed at any moment leaves only whole chunks.
Resuming runs exactly the chunks whose files are missing, so no finished run is lost or
repeated; and since each run depends only on the campaign's settings and its id, the rows
of a resumed campaign are those of an uninterrupted one. ``campaign.json`` holds the
settings; resuming with other settings is refused.
"""

import json
import os
from collections.abc import Callable, Iterable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

MANIFEST = "campaign.json"


def chunk_path(folder: Path, kind: str, index: int) -> Path:
    return folder / "chunks" / f"{kind}-{index:05d}.parquet"


class CampaignStore:
    """The chunk files of one campaign folder and its settings. With a ``schema`` every
    chunk is written with it, so that the folder reads as one table (`read_table` or
    `pandas.read_parquet` of ``folder / "chunks"``) even where a column is empty in a chunk."""

    def __init__(self, folder: Path, settings: dict, schema: pa.Schema | None = None):
        self.folder = Path(folder)
        self.schema = schema
        self.settings = json.loads(json.dumps(settings))  # as it reads back from JSON
        manifest = self.folder / MANIFEST
        if manifest.exists():
            saved = json.loads(manifest.read_text())
            if saved != self.settings:
                diff = sorted(
                    k
                    for k in set(saved) | set(self.settings)
                    if saved.get(k) != self.settings.get(k)
                )
                raise ValueError(
                    f"{self.folder} holds a campaign with other settings (differing: {diff}); "
                    "resume it with the same options or use another folder."
                )
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            tmp = manifest.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(self.settings, indent=2) + "\n")
            os.replace(tmp, manifest)
        (self.folder / "chunks").mkdir(parents=True, exist_ok=True)

    def done(self, kind: str, index: int) -> bool:
        return chunk_path(self.folder, kind, index).exists()

    def write(self, kind: str, index: int, rows: list[dict]) -> Path:
        """Write one finished chunk; it appears under its final name only when complete."""
        path = chunk_path(self.folder, kind, index)
        tmp = path.with_name(path.name + ".tmp")
        pq.write_table(pa.Table.from_pylist(rows, schema=self.schema), tmp)
        os.replace(tmp, path)
        return path

    def rows(self, kind: str) -> list[dict]:
        """Every stored row of ``kind``, in chunk order."""
        out = []
        for path in sorted((self.folder / "chunks").glob(f"{kind}-*.parquet")):
            out += pq.read_table(path).to_pylist()
        return out

    def table(self, kind: str) -> pa.Table | None:
        paths = sorted((self.folder / "chunks").glob(f"{kind}-*.parquet"))
        if not paths:
            return None
        # a column that is all null in one chunk is typed null there: promote across chunks
        return pa.concat_tables([pq.read_table(p) for p in paths], promote_options="default")


def chunks(ids: list[int], size: int) -> list[list[int]]:
    if size < 1:
        raise ValueError(f"chunk size must be >= 1, got {size}.")
    return [ids[i : i + size] for i in range(0, len(ids), size)]


class RunFailed(RuntimeError):
    """A run raised (other than by diverging, which is a row): ``run`` is its id, ``kind``
    its kind, ``error`` the exception's one-line text and ``details`` its traceback."""

    def __init__(self, run: int, kind: str, error: str, details: str = ""):
        super().__init__(f"{kind} run {run} failed: {error}")
        self.run, self.kind, self.error, self.details = run, kind, error, details

    def __reduce__(self):  # travels between processes with its fields
        return RunFailed, (self.run, self.kind, self.error, self.details)


class CampaignFailed(RuntimeError):
    """A chunk failed; the chunks that finished are stored (``stored`` of them this time)."""


class _Chunk:
    """``task`` over one chunk ``(index, ids)``: picklable, so any executor can ship it."""

    def __init__(self, task: Callable[[list[int]], Iterable[dict]]):
        self.task = task

    def __call__(self, item: tuple[int, list[int]]) -> list[dict]:
        return list(self.task(item[1]))


def run_chunks(
    store: CampaignStore,
    kind: str,
    ids: list[int],
    size: int,
    run: Callable[[list[int]], Iterable[dict]],
    executor=None,
    on_chunk: Callable[[int], None] | None = None,
) -> int:
    """Run the missing chunks of ``ids`` (``run(chunk_ids)`` gives their rows, a picklable
    callable) on ``executor`` (default: this process), writing each chunk as it finishes, in
    whatever order; ``on_chunk(n_runs)`` follows each. Return how many chunks were run now.

    When a chunk raises, no new chunk starts; those in flight finish and are stored, then
    `CampaignFailed` is raised from the error (a `RunFailed` names the run)."""
    from ._executors import LocalExecutor

    todo = [(i, part) for i, part in enumerate(chunks(ids, size)) if not store.done(kind, i)]
    executor = executor or LocalExecutor(1)
    ran, first_error = 0, None
    for (index, part), outcome in executor.map_unordered(_Chunk(run), todo):
        if isinstance(outcome, BaseException):
            if first_error is None:
                first_error = outcome
                executor.stop()
            continue
        store.write(kind, index, outcome)
        ran += 1
        if on_chunk:
            on_chunk(len(part))
    if first_error is not None:
        raise CampaignFailed(
            f"{first_error} (the {ran} {kind} chunks that finished this time are stored in "
            f"{store.folder}; the same command resumes after the cause is fixed)"
        ) from first_error
    return ran
