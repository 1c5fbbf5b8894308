"""The run harness: what turns the pure trainers of vtjax.train and vtjax.distill into run folders.

    from vtjax.runs import loop, policy
    loop.run(cfg, "runs/door")                       # train into a run folder (new, or a resume)
    agent = policy.load_agent("runs/door", seed=0)   # its policy back, for evaluation or watching

- `loop`: the host loop (chunks, evaluations, checkpoints, metrics, signals) and `run`.
- `record`: config.json, the run record (the one reader, `read_record`), and resume checks.
- `folders`: the run-folder layout (file names) and reading finished runs; `merge`: seeds trained
  apart gathered into one run folder.
- `checkpoint`, `policy`: orbax checkpoints of the train state; policy.npz of encoder and actor.
- `metrics`, `videos`, `guards`, `memory`, `files`: rows and TensorBoard, films, non-finite and
  signal guards, the memory check, atomic writes and the compile cache.
- `errors.RunError`: the harness's own error (a run it cannot start or continue as asked).

The core (config, train, sharding, distill, envs, render, agents) never imports this package.
"""
