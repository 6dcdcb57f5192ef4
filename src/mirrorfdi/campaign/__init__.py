"""Monte-Carlo campaigns: runs in chunks stored as Parquet files, resumable without loss or
duplication, run in this process, in local processes or on Ray, and summaries of the metric
distributions per method."""

from ._executors import Executor as Executor
from ._executors import LocalExecutor as LocalExecutor
from ._executors import RayExecutor as RayExecutor
from ._executors import executor as executor
from ._store import CampaignFailed as CampaignFailed
from ._store import CampaignStore as CampaignStore
from ._store import RunFailed as RunFailed
from ._store import chunks as chunks
from ._store import run_chunks as run_chunks
from ._summary import detection_rates as detection_rates
from ._summary import distribution_plot as distribution_plot
from ._summary import operating_plot as operating_plot
from ._summary import summarise as summarise
