"""The training loop of a run folder, shared by the command-line scripts.

    finals = run(cfg, pathlib.Path("runs/mine"), seeds=(0, 1))                     # new or resumed
    trainer = make_train(cfg)
    opts = RunOptions(checkpoint_every=10_000, keep=3, command=[])
    finals = train_run(trainer, cfg, {0: run_dir}, opts, resume={0: False})          # one seed
    finals = train_run(trainer, cfg, {0: d0, 1: d1}, opts, resume={0: False, 1: False},
                       multi=make_multi_seed(trainer, 2))                           # two, one program

`train_run` restores or initialises the seeds' state, then per chunk: trains, guards against
non-finite values (`vtjax.runs.guards`), evaluates when due (and writes the policy, policy.npz),
logs a metrics row (`vtjax.runs.metrics`), saves a checkpoint when due, and stops when a signal
asks. Ahead of it, `run` checks the run folder and its record (`vtjax.runs.record`) and the
memory (`vtjax.runs.memory`) before anything is allocated, and `compile_all` compiles the chunk
and the evaluation at once. `run`'s programs come from `builders` (`Builders`), so a caller
may train a stand-in.
"""

from __future__ import annotations

import collections
import concurrent.futures
import math
import os
import pathlib
import shutil
import sys
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np
from tqdm import tqdm

from vtjax import train as train_lib
from vtjax.agents import drqv2
from vtjax.config import TrainConfig
from vtjax.paper import PROTOCOL_DR
from vtjax.runs import checkpoint as ckpt
from vtjax.runs.errors import RunError
from vtjax.runs.files import write_json
from vtjax.runs.folders import EVAL_FILE, PROTOCOL_FILE, VIDEO_DIR, run_summary, seed_dir
from vtjax.runs.guards import NonFinite, StopFlag, Stopped, first_nonfinite
from vtjax.runs.memory import check_memory, gb, nbytes
from vtjax.runs.metrics import (Metrics, eval_summary, evaluation_record, summary_row, tb_status, tensorboard_writer,
                           write_row)
from vtjax.runs.policy import save_policy
from vtjax.runs.record import (RunOptions, check_new_folder, checkpoint_steps, finished, new_record, now, options_record,
                             versions)
from vtjax.train import episode_keys, seed_slice, stack_seeds


def log(message: str) -> None:
    """A line on stderr that does not break a progress bar."""
    tqdm.write(message, file=sys.stderr)


def _crossed(prev: int, step: int, every: int) -> bool:
    return step // every > prev // every


def compile_all(jobs: dict) -> tuple[dict, dict, float]:
    """Ahead-of-time compiles {name: (jitted fn, args)}: ({name: callable}, {name: s}, wall s).

    Lowering (tracing) runs here one after another; the XLA compilations run in threads at
    once, since XLA compiles with the GIL released. A function without `.lower` is returned
    as is, and its first call will include its compilation.
    """
    t0 = time.perf_counter()
    lowered = {name: fn.lower(*args) if hasattr(fn, "lower") else fn for name, (fn, args) in jobs.items()}

    def compile_one(item):
        name, low = item
        t = time.perf_counter()
        out = low.compile() if hasattr(low, "compile") else low
        return name, out, time.perf_counter() - t

    with concurrent.futures.ThreadPoolExecutor(len(jobs)) as pool:
        results = list(pool.map(compile_one, lowered.items()))
    return {n: f for n, f, _ in results}, {n: t for n, _, t in results}, time.perf_counter() - t0


def eta(remaining: int, per_chunk: int, chunk_s: float, eval_every: int, eval_s: float) -> float:
    """Seconds to train `remaining` agent steps: chunks at the recent chunk time, plus evaluations."""
    if remaining <= 0:
        return 0.0
    return math.ceil(remaining / per_chunk) * chunk_s + (remaining // eval_every + 1) * eval_s


def format_s(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


# Seconds of one DrQ-v2 update of the multipath agent (batch 256, 84 px, two encoders) on 2 CPU
# cores (BENCHMARKS.md, the agent update rows); `cpu_notice` scales it to a run's batch, images and cores.
CPU_UPDATE_S = 2.2


def _long(seconds: float) -> str:
    """A long duration in the unit a person plans with."""
    if seconds >= 2 * 86400:
        return f"{seconds / 86400:.1f} days"
    return f"{seconds / 3600:.1f} hours" if seconds >= 3600 else f"{seconds / 60:.0f} minutes"


NOTICE_AFTER_S = 3600  # a run whose updates alone are expected to take longer gets `cpu_notice`


def cpu_notice(cfg: TrainConfig, backend: str | None = None) -> str | None:
    """On a CPU, for a pixel agent trained by RL whose updates alone are expected to take over an
    hour there: that time, and the GPU-less way to a pixel policy (distillation); None otherwise."""
    if (backend or jax.default_backend()) != "cpu" or cfg.agent.observation != "pixels":
        return None
    a = cfg.agent
    encoders = 1 if a.fusion == "singlepath" else sum(s in cfg.sensors for s in ("camera", "tactile"))
    per_update = (CPU_UPDATE_S * a.batch_size / 256 * (cfg.image_size / 84) ** 2 * encoders / 2
                  * 2 / max(1, os.cpu_count() or 1))
    updates = max(0, cfg.steps - a.num_seed_frames) // a.update_every_steps
    if updates * per_update < NOTICE_AFTER_S:
        return None
    return (f"a pixel agent learns slowly on a CPU: {updates:,} updates at about {per_update:.2f} s each on "
            f"{os.cpu_count()} cores make about {_long(updates * per_update)} of updates alone. Without a GPU, "
            f"distil a state teacher instead (about an hour on 2 cores): run.py --task {cfg.task} --agent "
            f"{a.variant} --teacher experiments/results/{cfg.task}/state")


PROTOCOL_KEY = 10**9  # a seed's protocol episodes: fold_in(key(seed), PROTOCOL_KEY)


def evaluate_protocols(trainer, agent, key, episodes: int, evaluation: Callable = train_lib.evaluation) -> dict:
    """`agent` under Same, DR Dynamics and DR Visual, `episodes` each: per protocol the
    `evaluation_record` of its episodes (what protocol.json holds). `evaluation(cfg, dr,
    episodes)` gives each protocol's program (`vtjax.train.evaluation`)."""
    out = {}
    for name, dr in PROTOCOL_DR.items():
        t0 = time.perf_counter()
        r = jax.device_get(evaluation(trainer.config, dr, episodes)(agent, key))
        log(f"  {name}: {episodes} episodes in {time.perf_counter() - t0:.0f} s")  # minutes each on a CPU
        out[name] = evaluation_record(r)
    return out


def write_videos(agent, trainer, eval_key, count: int, run_dir: pathlib.Path, step: int) -> list[dict]:
    """GIFs (and mp4s, with imageio-ffmpeg) of the first `count` episodes of `trainer.evaluate`
    with `eval_key`, replayed in its env (the same reset keys, so the same episodes); their paths
    (relative to run_dir) and returns. One env for every seed, so the video program compiles once."""
    from vtjax.runs import videos as videos_lib  # Pillow and the GIF code only when videos are asked for

    t0 = time.perf_counter()
    keys = episode_keys(eval_key, trainer.config.eval_episodes)[:count]
    frames = videos_lib.rollout_frames(agent, trainer.eval_env, keys)
    records = videos_lib.write_video_records(frames, run_dir, VIDEO_DIR, prefix=f"final_step{step}",
                                             mp4=videos_lib.has_mp4())
    log(f"{len(records)} video(s) of the final evaluation in {run_dir / VIDEO_DIR} ({time.perf_counter() - t0:.1f} s)")
    return records




class Builders(NamedTuple):
    """How `run` builds its programs: a trainer of a config, a program of several seeds of it,
    and the protocols' evaluation programs."""

    make_train: Callable = train_lib.make_train
    make_multi_seed: Callable = train_lib.make_multi_seed
    evaluation: Callable = train_lib.evaluation  # (cfg, dr, episodes) -> jit of (agent, key) -> episodes


class _Group:
    """The seeds that one `train_run` trains together: their folders, one train state (stacked
    over seeds when there are several), its compiled functions, and each seed's checkpoints,
    metrics files and TensorBoard writer."""

    def __init__(self, trainer, cfg: TrainConfig, run_dirs: dict, opts: RunOptions, multi, position: str,
                 stop: StopFlag, evaluation: Callable):
        self.trainer, self.cfg, self.run_dirs, self.opts, self.multi = trainer, cfg, run_dirs, opts, multi
        self.evaluation = evaluation
        self.seeds, self.one, self.position, self.stop = list(run_dirs), multi is None, position, stop
        self.t_start, self.wall0 = time.perf_counter(), 0.0
        self.keys = {s: jax.random.split(jax.random.key(s)) for s in self.seeds}  # (init, eval) per seed
        self.label = {s: position if self.one else f"{position}seed {s}: " for s in self.seeds}
        self.last_eval, self.last_result = {}, {}
        # Seconds of the last chunks, without evaluation; only chunks with updates once there are
        # some, since seed-frame chunks (no updates) run many times faster.
        self.recent, self.recent_updating = collections.deque(maxlen=5), collections.deque(maxlen=5)

    def wall(self) -> float:
        return self.wall0 + time.perf_counter() - self.t_start

    def seed_state(self, j: int):
        return self.ts if self.one else seed_slice(self.ts, j)

    def restore(self, resume: dict, template, on_start) -> None:
        """Each seed's newest checkpoint (where `resume` says) or a fresh state, then its metrics
        files cut back to that step; no file is touched until every state is ready."""
        states, metas = {}, {}
        for s in self.seeds:
            if resume[s]:
                if template is None:
                    template = jax.eval_shape(self.trainer.init, self.keys[s][0])
                with ckpt.Checkpoints(self.run_dirs[s] / ckpt.CHECKPOINT_DIR, create=False) as c:
                    states[s], metas[s] = c.restore(template)
            else:
                states[s] = self.trainer.init(self.keys[s][0])
        starts = {s: int(states[s].step) for s in self.seeds}
        if len(set(starts.values())) > 1:
            raise ValueError(f"seeds trained together must start from one step, got {starts}")
        for s in self.seeds:
            on_start(s)
        self.metrics = {s: Metrics(self.run_dirs[s]) for s in self.seeds}
        for s in self.seeds:
            kept = self.metrics[s].truncate(int(metas[s]["step"]) if s in metas else 0)
            if s in metas:
                self.wall0 = max(self.wall0, float(metas[s].get("wall_s", kept[-1]["wall_s"] if kept else 0.0)))
                log(f"{self.position}resumed {self.run_dirs[s]} at step {starts[s]} "
                    f"({time.perf_counter() - self.t_start:.1f} s)")
        ts = states[self.seeds[0]] if self.one else stack_seeds([states[s] for s in self.seeds])
        del states
        # Committed like a restored state, so a fresh run and its resume compile the same
        # program (commitment changes the lowered HLO, hence the compilation cache key).
        self.ts = jax.block_until_ready(jax.device_put(ts, jax.tree.map(lambda x: x.sharding, ts)))
        if len(metas) < len(self.seeds):
            log(f"{self.position}initialised in {time.perf_counter() - self.t_start:.1f} s")
        self.step = self.start_step = starts[self.seeds[0]]
        self.resumed = set(metas)

    def compile(self) -> None:
        """Opens the checkpoints, compiles the chunk and the evaluation, opens the TensorBoard writers."""
        cfg, seeds, one = self.cfg, self.seeds, self.one
        self.ckpts = {s: ckpt.Checkpoints(self.run_dirs[s] / ckpt.CHECKPOINT_DIR, keep=self.opts.keep,
                                          cleanup_tmp=True) for s in seeds}
        buffer = getattr(self.ts, "buffer", None)
        each = "" if one else " per seed"
        slots = f"{buffer.reward.size // len(seeds):,} transitions{each}, " if buffer is not None else ""
        log(f"{self.position}train state {gb(nbytes(self.ts))} (replay {slots}{gb(nbytes(buffer))}: "
            f"agent.replay_capacity {cfg.agent.replay_capacity:,} or what {cfg.steps:,} steps write, whichever is less), about what "
            f"{'each checkpoint writes' if one else 'the checkpoints write together'} before compression")
        fns, compile_s, self.compile_wall = compile_all({
            "train_chunk": ((self.trainer if one else self.multi).train_chunk, (self.ts,)),
            "evaluate": (self.trainer.evaluate, (self.seed_state(0).agent, self.keys[seeds[0]][1]))})
        self.chunk_fn, self.eval_fn = fns["train_chunk"], fns["evaluate"]
        per_chunk = self.trainer.iterations_per_chunk * cfg.num_envs
        log(f"{self.position}compiled in {self.compile_wall:.1f} s (train_chunk {compile_s['train_chunk']:.1f} s, "
            f"evaluate {compile_s['evaluate']:.1f} s, in parallel); {per_chunk} agent steps per chunk"
            + ("" if one else f" for each of {len(seeds)} seeds"))
        self.writers = {s: tensorboard_writer(self.run_dirs[s], purge_step=self.step + 1 if s in self.resumed
                                              else None) for s in seeds}
        # On a terminal a tqdm bar (its ETA from the measured chunk rate: compilation is already
        # done); in a log file only the evaluation lines, each with its own ETA.
        names = f"seed {seeds[0]}" if one else f"seeds {','.join(map(str, seeds))}"
        self.bar = tqdm(total=cfg.steps, initial=min(self.step, cfg.steps), unit="step", dynamic_ncols=True,
                        smoothing=0.1, desc=f"{self.position}{cfg.task} {cfg.agent.variant} {names}",
                        file=sys.stderr, disable=not sys.stderr.isatty())

    def train_chunk(self) -> tuple[int, dict, float]:
        """One compiled chunk: (the step before it, {seed: its summary}, seconds)."""
        t0 = time.perf_counter()
        self.ts, summary = self.chunk_fn(self.ts)
        summary = jax.device_get(summary)
        chunk_s = time.perf_counter() - t0
        self.chunk_end = time.time()  # the rows' "time": the chunk's end, before any evaluation
        prev, self.step = self.step, int(np.max(np.asarray(self.ts.step)))
        own = {s: summary if self.one else {k: np.asarray(v)[j] for k, v in summary.items()}
               for j, s in enumerate(self.seeds)}
        updating = float(np.mean([float(own[s].get("updates", 1.0)) for s in self.seeds])) > 0
        (self.recent_updating if updating else self.recent).append(chunk_s)
        return prev, own, chunk_s

    def guard(self, prev: int, own: dict) -> None:
        """NonFinite, before the chunk is logged or saved, when a summary value, an observation or
        reward, or an agent leaf is not finite."""
        bad = first_nonfinite(own, self.ts.agent, stacked=not self.one)
        if bad is not None:
            s, what = bad
            raise self.diverged(s, f"{what} at step {self.step} (the chunk of steps {prev}-{self.step}, seed {s})")

    def diverged(self, s: int, what: str) -> NonFinite:
        """The error that stops a diverged run: `what` was non-finite; where seed `s` can resume."""
        latest = self.ckpts[s].latest_step()
        kept = (f"the newest good checkpoint is step {latest} in {self.ckpts[s].directory}" if latest is not None
                else "no checkpoint was written yet")
        return NonFinite(f"training diverged: non-finite {what}; stopped without logging or saving that chunk; {kept}")

    def evaluate(self, j: int, at: int) -> tuple[dict, float]:
        t0 = time.perf_counter()
        s = self.seeds[j]
        result = jax.device_get(self.eval_fn(self.seed_state(j).agent, jax.random.fold_in(self.keys[s][1], at)))
        return result, time.perf_counter() - t0

    def evaluate_all(self) -> None:
        """Every seed's evaluation at this step; NonFinite on a non-finite return."""
        for j, s in enumerate(self.seeds):
            self.last_result[s], eval_s = self.evaluate(j, self.step)
            self.last_eval[s] = {**eval_summary(self.last_result[s]), "eval_s": eval_s}
            if not math.isfinite(self.last_eval[s]["eval_return_mean"]):
                raise self.diverged(s, f"evaluation return at step {self.step} (seed {s})")

    def log_rows(self, prev: int, own: dict, chunk_s: float, evaluated: bool) -> dict:
        """Each seed's metrics row of this chunk, written; the evaluation lines when it evaluated."""
        rows = {}
        for s in self.seeds:
            rows[s] = {"step": self.step, "time": self.chunk_end, "wall_s": None, "chunk_s": chunk_s,
                       "env_steps_per_s": (self.step - prev) * len(self.seeds) / chunk_s,
                       "updates_per_s": float(own[s].get("updates", 0.0)) / chunk_s,
                       "compile_s": self.compile_wall if prev == self.start_step else None, **summary_row(own[s]),
                       **dict.fromkeys(Metrics.EVAL)}  # the same keys in every row, None where no eval ran
            if evaluated:
                rows[s].update(self.last_eval[s])
        if evaluated:
            self._log_evaluation(prev, rows)
        for s in self.seeds:
            rows[s]["wall_s"] = self.wall()
            write_row(self.metrics[s], self.writers[s], rows[s])
        return rows

    def _log_evaluation(self, prev: int, rows: dict) -> None:
        cfg = self.cfg
        timed = self.recent_updating or self.recent
        eval_s = sum(e["eval_s"] for e in self.last_eval.values())
        left = eta(cfg.steps - self.step, self.step - prev, sum(timed) / len(timed), cfg.eval_every, eval_s)
        # Before the first update no chunk with updates is timed: the ETA is a lower bound.
        bound = "" if self.recent_updating or cfg.steps <= cfg.agent.num_seed_frames else ">= "
        for s in self.seeds:
            e = self.last_eval[s]
            log(f"{self.label[s]}step {self.step}/{cfg.steps}: eval return {e['eval_return_mean']:.2f} ± "
                f"{e['eval_return_std']:.2f}, success {e['eval_success_rate']:.2f}, contacts "
                f"{e['eval_contacts_mean']:.1f}; {rows[s]['env_steps_per_s']:.1f} steps/s training, "
                f"ETA {bound}{format_s(left)}")

    def save_policies(self) -> None:
        """Each seed's policy.npz: enough to evaluate a run cut short."""
        if isinstance(self.ts.agent, drqv2.AgentState):
            for j, s in enumerate(self.seeds):
                save_policy(self.run_dirs[s] / ckpt.POLICY_FILE, self.seed_state(j).agent, self.step)

    def save_all(self, wall_s: float) -> None:
        for j, s in enumerate(self.seeds):
            self.ckpts[s].save(self.step, self.seed_state(j), meta={"wall_s": wall_s, "seed": s})

    def stop_here(self, wall_s: float):
        """Saves every seed's state (a no-op where this step is saved already) and raises Stopped."""
        self.save_all(wall_s)
        raise Stopped(self.stop.signum, self.step, self.run_dirs[self.seeds[0]] / ckpt.CHECKPOINT_DIR / str(self.step))

    def progress(self, rows: dict) -> None:
        self.bar.update(min(self.step, self.cfg.steps) - self.bar.n)
        postfix = {"steps/s": f"{rows[self.seeds[0]]['env_steps_per_s']:.1f}"}
        if self.last_eval:
            postfix["eval"] = f"{np.mean([e['eval_return_mean'] for e in self.last_eval.values()]):.1f}"
        self.bar.set_postfix(postfix, refresh=True)

    def close(self) -> None:
        self.bar.close()
        for s in self.seeds:
            if self.writers[s] is not None:
                self.writers[s].close()
            self.ckpts[s].close()

    def finish(self) -> dict:
        """Each seed's final evaluation (eval.json), then its videos and protocols where asked."""
        finals = {}
        for j, s in enumerate(self.seeds):
            if s not in self.last_result:  # resumed at or past the target: evaluate the restored agent
                self.last_result[s], _ = self.evaluate(j, self.step)
            final = {"step": self.step, "seed": s, **evaluation_record(self.last_result[s])}
            write_json(self.run_dirs[s] / EVAL_FILE, final)
            if self.opts.videos:
                self._videos(j, final)
            if self.opts.protocol_episodes:
                self._protocols(j)
            finals[s] = final
        return finals

    def _videos(self, j: int, final: dict) -> None:
        # After eval.json: a video that cannot be made (a missing Pillow, a full disk) costs the
        # videos and a warning, not the trained run's results.
        s = self.seeds[j]
        try:
            final["videos"] = write_videos(self.seed_state(j).agent, self.trainer,
                                           jax.random.fold_in(self.keys[s][1], self.step), self.opts.videos,
                                           self.run_dirs[s], self.step)
        except Exception as e:  # noqa: BLE001
            final["videos_error"] = f"{type(e).__name__}: {(str(e).splitlines() or [''])[0]}"
            log(f"{self.label[s]}warning: no videos of the final evaluation ({final['videos_error']}); eval.json and "
                "the checkpoints are complete")
        write_json(self.run_dirs[s] / EVAL_FILE, final)

    def _protocols(self, j: int) -> None:
        s = self.seeds[j]
        t0 = time.perf_counter()
        agent = self.seed_state(j).agent
        policy = drqv2.policy_only(agent) if isinstance(agent, drqv2.AgentState) else agent
        protocol = evaluate_protocols(self.trainer, policy, jax.random.fold_in(jax.random.key(s), PROTOCOL_KEY),
                                      self.opts.protocol_episodes, self.evaluation)
        protocol.update(step=self.step, seed=s, wall_s=round(time.perf_counter() - t0, 1))
        write_json(self.run_dirs[s] / PROTOCOL_FILE, protocol)
        log(f"{self.label[s]}protocols of the final agent: " + ", ".join(
            f"{k} {v['return_mean']:.1f} ± {v['return_std']:.1f}" for k, v in protocol.items() if isinstance(v, dict)))


def train_run(trainer, cfg: TrainConfig, run_dirs: dict, opts: RunOptions, resume: dict, multi=None,
              position: str = "", on_start=lambda seed: None, template=None, stop: StopFlag | None = None,
              evaluation: Callable = train_lib.evaluation) -> dict:
    """Trains the seeds of `run_dirs` ({seed: run folder}) to cfg.steps, together, and returns
    {seed: final evaluation (eval.json)}.

    One seed runs `trainer.train_chunk`; several run `multi.train_chunk` (a
    `vtjax.train.make_multi_seed` program of that many seeds, in `run_dirs`' order): every
    leaf of the state gains a seed axis, and the seeds advance in lockstep. Each seed keeps its
    own folder: metrics, TensorBoard events, checkpoints (its slice of the state), eval.json.

    `resume[seed]`: restore that seed's newest checkpoint first (CheckpointError if it cannot);
    the seeds must then start from one step. No file of a folder is touched until every state is
    ready; `on_start(seed)` runs for each seed then, before any file of the run is written.
    `template`: one seed's train state shapes (``jax.eval_shape(trainer.init, key)``; computed if
    None). `stop`: a StopFlag; once set, the run saves every seed's checkpoint after its chunk
    and raises Stopped. Non-finite values after a chunk raise NonFinite, with that chunk neither
    logged nor saved. At each evaluation every seed's policy (encoder and actor) goes to its
    policy.npz, so a run cut short can be evaluated; `opts.checkpoint_every` 0 keeps no
    checkpoints but the one a signal asks for. With `opts.videos` > 0, the first `opts.videos`
    episodes of each seed's final evaluation are replayed in the trainer's evaluation env and
    written to its videos/; with `opts.protocol_episodes` > 0, each seed's final agent is
    evaluated under every protocol (protocol.json), by `evaluation`'s programs.
    """
    if (multi is None) != (len(run_dirs) == 1) or (multi is not None and multi.seeds != len(run_dirs)):
        raise ValueError(f"{len(run_dirs)} seeds need a multi-seed program of as many seeds, got {multi}")
    group = _Group(trainer, cfg, run_dirs, opts, multi, position, stop or StopFlag(), evaluation)
    group.restore(resume, template, on_start)
    group.compile()
    try:
        if group.stop.signum is not None and group.step < cfg.steps:  # a signal during start-up or compilation
            group.stop_here(group.wall())
        while group.step < cfg.steps:
            prev, own, chunk_s = group.train_chunk()
            group.guard(prev, own)
            due = _crossed(prev, group.step, cfg.eval_every) or group.step >= cfg.steps
            if due:
                group.evaluate_all()
            rows = group.log_rows(prev, own, chunk_s, evaluated=due)
            if due:
                group.save_policies()
            wall_s = rows[group.seeds[-1]]["wall_s"]
            if opts.checkpoint_every and (_crossed(prev, group.step, opts.checkpoint_every) or group.step >= cfg.steps):
                group.save_all(wall_s)
            if group.stop.signum is not None and group.step < cfg.steps:
                group.stop_here(wall_s)
            group.progress(rows)
    finally:
        group.close()
    return group.finish()


def _build(cfg: TrainConfig, out: pathlib.Path, opts: RunOptions, builders: Builders) -> tuple:
    """(trainer, one seed's state shapes, memory estimate, build seconds), after checking that
    the state fits the device; warns when the disk may not hold the kept checkpoints."""
    t0 = time.perf_counter()
    trainer = builders.make_train(cfg)
    template = jax.eval_shape(trainer.init, jax.random.key(cfg.seed))
    build_s = time.perf_counter() - t0
    mem = check_memory(template, cfg)
    disk = shutil.disk_usage(next(p for p in [out.absolute(), *out.absolute().parents] if p.exists())).free
    if disk < (opts.keep + 1) * mem["state"]:
        log(f"warning: {gb(disk)} free on the disk of {out}, but each checkpoint writes up to "
            f"{gb(mem['state'])} and {opts.keep} are kept (plus one being written)")
    return trainer, template, mem, build_s


def _plan(folder_of: dict, record: dict | None, steps: int) -> tuple[dict, dict, dict]:
    """({seed: final} of seeds that reached `steps` already, {start step: seeds}, {seed: resumed})."""
    finals, groups, resumed = {}, {}, {}
    for seed, run_dir in folder_of.items():
        saved = checkpoint_steps(run_dir) if record is not None else []
        if saved and (done := finished(run_dir, steps)) is not None:
            log(f"{run_dir} already reached step {done['step']}; skipped")
            finals[seed] = done
            continue
        resumed[seed] = bool(saved)
        groups.setdefault(saved[-1] if saved else 0, []).append(seed)
    return finals, groups, resumed


def _write_summary(out: pathlib.Path, finals: dict) -> None:
    """The run folder's eval.json: each seed's final evaluation in brief, and their mean."""
    write_json(out / EVAL_FILE, run_summary(finals))
    for seed, f in finals.items():
        log(f"seed {seed}: final eval at step {f['step']}: return {f['return_mean']:.2f} ± {f['return_std']:.2f}, "
            f"success {f['success_rate']:.2f}")


def run(cfg: TrainConfig, out: pathlib.Path, seeds=None, opts: RunOptions | None = None, record: dict | None = None,
        preset: str | None = None, stop: StopFlag | None = None, builders: Builders = Builders(),
        extra: dict | None = None, notice: str | None = None) -> dict:
    """Trains `seeds` (default: cfg.seed alone) of `cfg` in the run folder `out`; returns
    {seed: final evaluation (its eval.json)} and writes the folder's eval.json summary.

    record None: a new run (`out` must be absent or empty: `check_new_folder`); the seeds train together
    in one program (`builders.make_multi_seed`, `opts.seed_layout`). record: the saved config.json of a
    resume (`read_resume_record` + `check_resume`): seeds with a checkpoint continue from it,
    seeds that reached cfg.steps are skipped, and seeds that stopped at different steps train
    each such group in turn. A config that cannot be built raises `vtjax.config.ConfigError`,
    and a train state that cannot fit the device RunError, before anything is written; no
    run-folder file is written until the first seed's state is ready. A signal (`stop`) raises
    Stopped after saving. `builders` makes the trainer and the multi-seed program (default:
    `vtjax.train`'s). `extra`: more fields of a new run's config.json (a student's "distill"
    record: its teacher and DAgger settings). `notice`: a line logged once the run is validated
    and built, before anything is written (`cpu_notice`).
    """
    if record is None:
        check_new_folder(out)
    seeds = tuple(seeds) if seeds is not None else (cfg.seed,)
    opts = opts or RunOptions(checkpoint_every=cfg.eval_every, keep=3, command=[])
    stop = stop or StopFlag()
    if opts.videos > cfg.eval_episodes:
        raise RunError(f"videos ({opts.videos}) must be at most eval_episodes ({cfg.eval_episodes}): only the "
                         "final evaluation's episodes are recorded")
    trainer, template, mem, build_s = _build(cfg, out, opts, builders)
    if notice:
        log(notice)
    if stop.signum is not None:
        raise Stopped(stop.signum, None, None)

    # Everything is validated: files are written from here on, each run folder's only once its
    # state is ready (a resume whose checkpoint turns out unreadable leaves the folder as it was).
    tb, started = tb_status(), now()
    top_written = False

    def write_top():
        nonlocal top_written
        if top_written:
            return
        out.mkdir(parents=True, exist_ok=True)
        if record is None:
            rec = {**new_record(cfg, seeds, opts, preset, tb), **(extra or {})}
        else:
            rec = {**record, **options_record(opts)}
            rec["config"].setdefault("agent", {})["num_train_steps"] = cfg.steps
            rec["resumed"] = [*rec.get("resumed", []), {"command": opts.command, "time": started,
                                                        "versions": versions()}]
        write_json(out / ckpt.CONFIG_FILE, rec)
        top_written = True
        avail = f"{gb(mem['available'])} available" if mem["available"] is not None else mem["source"]
        log(f"run folder {out} ({cfg.task}, {cfg.agent.variant}, sensors {','.join(cfg.sensors)}, {cfg.steps} steps, "
            f"seeds {list(seeds)}); trainer built in {build_s:.1f} s; train state {gb(mem['state'])} ({avail}); "
            f"TensorBoard: {tb}")

    folder_of = {s: seed_dir(out, s) for s in seeds}
    finals, groups, resumed = _plan(folder_of, record, cfg.steps)

    def on_start(seed):
        write_top()
        folder_of[seed].mkdir(exist_ok=True)

    try:
        for i, group in enumerate(groups.values()):
            if stop.signum is not None:
                raise Stopped(stop.signum, None, None)
            position = f"[{i + 1}/{len(groups)}] " if len(groups) > 1 else ""
            multi = builders.make_multi_seed(trainer, len(group), opts.seed_layout) if len(group) > 1 else None
            try:
                finals.update(train_run(trainer, cfg, {s: folder_of[s] for s in group}, opts,
                                        resume={s: resumed[s] for s in group}, multi=multi, position=position,
                                        on_start=on_start, template=template, stop=stop,
                                        evaluation=builders.evaluation))
            except ckpt.CheckpointError as e:
                raise RunError(f"cannot resume: {e}") from None
    except Stopped as e:
        e.out, e.written = out, top_written
        raise
    finals = {seed: finals[seed] for seed in seeds}  # in the seeds' order
    _write_summary(out, finals)
    return finals


__all__ = ["Builders", "compile_all", "cpu_notice", "eta", "evaluate_protocols", "format_s", "log", "run", "train_run",
           "write_videos"]
