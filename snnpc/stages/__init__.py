"""The stages of the Table-1 run, one module each, that `snnpc.pipeline.reproduce` runs.

In the order they run:

- `demonstrations`: the run's iLQG demonstrations, collected once and cached.
- `training`: every Table-1 model of one seed, trained (or loaded) and saved.
- `evaluation`: the test conditions, and each trained model flown from them, its rollouts
  cached.
- `policy_search`: mirror-descent GPS iterations after the supervised phase.

Each stage takes the run's `snnpc.settings.Settings` and `snnpc.settings.Seeds`, writes its
outputs into the run folder atomically and reads them back instead of recomputing them.
"""
