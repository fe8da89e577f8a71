"""Robustness campaigns: declared in TOML, run on Dask, stored in Parquet, resumable,
reported, replayable.

* :mod:`~pkmcross.experiments.campaigns.config` — the TOML schema and the validated, frozen
  :class:`CampaignConfig` (normalised form and hash stored with the results);
* :mod:`~pkmcross.experiments.campaigns.trial` — one trial, a pure function of (config, cell, trial);
* :mod:`~pkmcross.experiments.campaigns.run` — chunks of trials as Dask tasks (embedded LocalCluster or
  any scheduler by address); the driver stores each finished chunk;
* :mod:`~pkmcross.experiments.campaigns.store` — the campaign directory: one Parquet file per chunk,
  written atomically, resumable;
* :mod:`~pkmcross.experiments.campaigns.report` — success rates with Wilson intervals, heatmaps,
  histograms, the worst trials with their replay commands, ``summary.md``.
"""

from pkmcross.experiments.campaigns.config import (CampaignConfig, ConfigError, Factor,
                                                   load_config, parse_config, schema)
from pkmcross.experiments.campaigns.run import (CampaignError, execute, plan, run_campaign,
                                                run_chunk)
from pkmcross.experiments.campaigns.store import CampaignStore, StoreError
from pkmcross.experiments.campaigns.trial import (columns, draw_trial, parse_trial_id, run_trial,
                                                  simulate_trial, trial_id)

__all__ = ["CampaignConfig", "ConfigError", "Factor", "load_config", "parse_config", "schema",
           "CampaignError", "execute", "plan", "run_campaign", "run_chunk", "CampaignStore",
           "StoreError", "columns", "draw_trial", "parse_trial_id", "run_trial",
           "simulate_trial", "trial_id"]
