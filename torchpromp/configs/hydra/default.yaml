run:
  dir: outputs/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: multirun/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
  # one folder (and TensorBoard run) per job, named by its values: 0_model.n_components=1
  # (tp_dirname: names over 120 bytes are cut and end in a hash of the whole name)
  subdir: ${hydra.job.num}_${tp_dirname:${hydra.job.override_dirname}}
job:
  chdir: false
  config:
    override_dirname:
      exclude_keys: [data.path, data.observed, data.columns, ckpt_path, progress]
