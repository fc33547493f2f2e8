"""Hydra callback that aggregates a multirun when its last job has returned.

Experiments enable it with

    hydra:
      callbacks:
        aggregate:
          _target_: nats_jax.sweep.Aggregate

and set `aggregate.kind` (curves | agents | sparsity | travel | budget | noise),
`aggregate.threshold`, `aggregate.title` and `aggregate.paired` ([a, b]: the paired
comparison of two policies). The table and figure land in the sweep
folder.
"""

from __future__ import annotations

import sys
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig


class Aggregate(Callback):
    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        from nats_jax.aggregate import AggregateError, aggregate

        agg = config.get("aggregate", {})
        sweep_dir = config.hydra.sweep.dir
        try:
            info = aggregate(
                [sweep_dir],
                sweep_dir,
                kind=agg.get("kind", "curves"),
                threshold=float(agg.get("threshold", 0.7)),
                title=agg.get("title", ""),
                paired=tuple(agg["paired"]) if agg.get("paired") else None,
            )
        except AggregateError as e:
            print(f"aggregate: error: {e}", file=sys.stderr)
            return
        print(f"aggregated {info['jobs']} jobs: {info['table']}, {info['figure']}")
