"""``darc tune``: every controller's gains tuned by closed-loop simulation under one budget (docs/tuning.md).

- :mod:`.spec` reads and checks a tuning spec (docs/tuning.md §1);
- :mod:`.space` maps a controller's searched gains to Optuna parameters and back (§1, "structure");
- :mod:`.cells` turns training and holdout blocks into cells and a trial's gains into run tasks (§2);
- :mod:`.budget` prices a trial's runs: objective, budget terms, Optuna constraints (§3);
- :mod:`.pool` runs a batch of tasks on the campaign executors' workers, kept alive between batches (§4);
- :mod:`.study` drives the Optuna studies ask-and-tell (§4);
- :mod:`.outputs` writes the config fragments and trials.parquet (§5);
- :mod:`.holdout` evaluates tuned against default gains on the held-out cells (§5);
- :mod:`.report` writes report.md and report.html (§5);
- :mod:`.check` runs the random-search check of a tuned folder (§7).
"""
