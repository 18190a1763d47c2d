# Lightning Trainer; max_epochs follows the model's constant + decay schedule.
_target_: lightning.pytorch.trainer.Trainer
default_root_dir: ${paths.output_dir}
max_epochs: ${add:${model.n_epochs},${model.n_epochs_decay}}
max_steps: -1             # training BATCHES in the train app (fluidgan.callbacks.BatchLimit), -1: no limit;
                          # Lightning's global_step counts optimizer steps (2 per batch: G and D)
accelerator: auto
devices: 1
precision: 32-true        # 32-true | bf16-mixed | 16-mixed
check_val_every_n_epoch: 1
log_every_n_steps: 10
num_sanity_val_steps: 0
deterministic: false
enable_progress_bar: true
