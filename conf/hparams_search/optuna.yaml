# @package _global_
# Optuna study through hydra-optuna-sweeper: python -m fluidgan.train +experiment=quickstart hparams_search=optuna
# The train app returns the best ${monitor} of each trial; direction must match monitor_mode (max).
defaults:
  - override /hydra/sweeper: optuna

hydra:
  mode: MULTIRUN
  sweeper:
    _target_: hydra_plugins.hydra_optuna_sweeper.optuna_sweeper.OptunaSweeper
    storage: null
    study_name: ${task_name}
    n_jobs: 1
    direction: maximize
    n_trials: 8
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
      n_startup_trials: 4
    params:
      loss.lr: tag(log, interval(5e-5, 1e-3))
      model.lambda_l1: choice(25.0, 50.0, 100.0, 200.0)
