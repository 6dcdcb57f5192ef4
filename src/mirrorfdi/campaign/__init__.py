"""Monte-Carlo campaigns: runs in chunks stored as Parquet files, resumable without loss or
duplication, and summaries of the metric distributions per method."""

from ._store import CampaignStore as CampaignStore
from ._store import chunks as chunks
from ._store import run_chunks as run_chunks
from ._summary import distribution_plot as distribution_plot
from ._summary import summarise as summarise
