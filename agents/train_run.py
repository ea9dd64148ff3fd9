"""One training run, step by step: build (envs, model, callbacks), learn, finish (save, curve)."""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from agents.agent_file import AGENT_SUFFIX, save_agent, versions
from agents.config import TrainConfig
from agents.curves import plot_curve
from agents.residual import algo_class, metadata_path
from agents.train import (
    TRAIN_SEEDS,
    VALID_SEEDS,
    RunPaths,
    TrainingFailed,
    TrainingInterrupted,
    base_policy_return,
    command_line,
    init_near_zero,
    make_env_fn,
    replay_buffer_for,
    warn_no_buffer,
    write_json,
)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt inside the block (main thread only: elsewhere Python
    cannot install handlers), so a terminated run saves its checkpoint like an interrupted one."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class TrainRun:
    """The parts of one ``train()`` call; ``written`` collects every file it creates."""

    def __init__(
        self,
        algo: str,
        env_id: str,
        cfg: TrainConfig,
        seed: int,
        n_envs: int,
        paths: RunPaths,
        progress_bar: bool,
        written: list[Path],
        threads: int = 1,  # torch intra-op threads (train sets them; recorded in the metadata)
    ) -> None:
        self.algo, self.env_id, self.cfg, self.seed = algo, env_id, cfg, seed
        self.n_envs, self.paths, self.progress_bar, self.written = (
            n_envs,
            paths,
            progress_bar,
            written,
        )
        self.threads = threads
        self.model: Any = None
        self.venv: Any = None
        self.eval_env: Any = None
        self.start_steps = 0

    # ------------------------------------------------------------------ build
    def build(self, resume: str | Path | None, replay_buffer: str | Path | None) -> None:
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

        p, cfg = self.paths, self.cfg
        p.monitor.mkdir(parents=True, exist_ok=True)
        vec_cls = SubprocVecEnv if cfg.vec_env == "subproc" and self.n_envs > 1 else DummyVecEnv
        self.venv = make_vec_env(
            make_env_fn(self.env_id, cfg, TRAIN_SEEDS, self.seed),
            n_envs=self.n_envs,
            seed=self.seed,
            monitor_dir=str(p.monitor),
            vec_env_cls=vec_cls,
        )
        # the same validation episodes at every evaluation (n episodes + the vector env's reset)
        n_eval = cfg.n_eval_episodes
        self.eval_env = make_vec_env(
            make_env_fn(self.env_id, cfg, VALID_SEEDS, self.seed + 1, cycle=n_eval + 1),
            n_envs=1,
            seed=self.seed + 1,
        )
        if resume is None:
            self.model = self._new_model()
        else:
            self.model = self._load_checkpoint(Path(resume), replay_buffer)

    def _algo_kwargs(self) -> dict[str, Any]:
        kw = dict(self.cfg.algo_kwargs)
        if self.algo == "td3" and "action_noise" not in kw:
            from stable_baselines3.common.noise import NormalActionNoise

            sigma = self.cfg.action_noise_sigma
            kw["action_noise"] = NormalActionNoise(np.zeros(5), sigma * np.ones(5))
        return kw

    def _new_model(self) -> Any:
        cfg = self.cfg
        policy_kwargs = dict(cfg.policy_kwargs)  # SB3 adds keys to it
        if self.algo == "ppo" and cfg.residual:
            policy_kwargs.setdefault("log_std_init", cfg.init_log_std)
        model = algo_class(self.algo)(
            "MlpPolicy" if cfg.flat_features else "MultiInputPolicy",
            self.venv,
            seed=self.seed,
            verbose=0,
            device="cpu",
            tensorboard_log=str(self.paths.run_dir / "tb"),
            policy_kwargs=policy_kwargs,
            **self._algo_kwargs(),
        )
        if cfg.residual:
            init_near_zero(model, self.algo, cfg.init_gain, cfg.init_log_std)
        return model

    def _load_checkpoint(self, ckpt: Path, replay_buffer: str | Path | None) -> Any:
        cls = algo_class(self.algo)
        # the user named this checkpoint (--resume) and marked it trusted (--trust-pickle)
        model = cls.load(
            str(ckpt), env=self.venv, device="cpu", tensorboard_log=str(self.paths.run_dir / "tb")
        )
        if hasattr(model, "load_replay_buffer"):
            buffer = replay_buffer_for(ckpt, replay_buffer)
            if buffer is None:
                warn_no_buffer(ckpt)
            else:
                model.load_replay_buffer(str(buffer))
        self.start_steps = int(model.num_timesteps)
        return model

    def _callbacks(self) -> Any:
        from stable_baselines3.common.callbacks import CallbackList, EvalCallback

        from agents.checkpoints import AgentCheckpointCallback

        cfg, p = self.cfg, self.paths

        def per_env(steps: int) -> int:  # callbacks count vector steps
            return max(1, int(steps) // self.n_envs)

        return CallbackList(
            [
                EvalCallback(
                    self.eval_env,
                    n_eval_episodes=cfg.n_eval_episodes,
                    eval_freq=per_env(cfg.eval_freq),
                    best_model_save_path=str(p.run_dir / "best"),
                    log_path=str(p.run_dir / "eval"),
                    deterministic=True,
                ),
                AgentCheckpointCallback(
                    save_freq=per_env(cfg.checkpoint_freq),
                    save_path=p.checkpoints,
                    name_prefix=p.name,
                    metadata=self.base_metadata(),
                ),
            ]
        )

    # ------------------------------------------------------------------ learn
    def learn(self, timesteps: int) -> float:
        """Train up to ``timesteps`` in total; Ctrl-C (TrainingInterrupted) or an error once
        learning has started (TrainingFailed) saves a checkpoint first."""
        remaining = max(0, timesteps - self.start_steps)
        callbacks = self._callbacks()
        t0 = time.perf_counter()
        try:
            with _sigterm_as_interrupt():  # `kill`, a job scheduler's stop: the same as Ctrl-C
                self.model.learn(
                    total_timesteps=remaining,
                    callback=callbacks,
                    progress_bar=self.progress_bar,
                    reset_num_timesteps=self.start_steps == 0,
                    tb_log_name=self.paths.name,
                )
        except KeyboardInterrupt:
            raise TrainingInterrupted(self.save_checkpoint()) from None
        except Exception as exc:  # keep what was learnt: a crash late in a run loses nothing
            try:
                checkpoint = self.save_checkpoint()
            except Exception:
                raise exc from None
            raise TrainingFailed(checkpoint, exc) from exc
        return time.perf_counter() - t0

    def save_checkpoint(self) -> Path:
        """An SB3 zip + replay buffer + agent file at the current step count (resumable)."""
        from agents.checkpoints import save_checkpoint

        return save_checkpoint(
            self.model, self.paths.checkpoints, self.paths.name, self.base_metadata()
        )

    # ------------------------------------------------------------------ finish
    def base_metadata(self) -> dict[str, Any]:
        cfg = self.cfg
        return {
            "algo": self.algo,
            "env_id": self.env_id,
            "residual": cfg.residual,
            "scale": cfg.scale,
            "residual_penalty": cfg.residual_penalty,
            "base_policy": cfg.base_policy,
            "features": cfg.features,
            "flat_features": cfg.flat_features,
            "env_kwargs": cfg.to_dict()["env_kwargs"],
            "servo_kwargs": cfg.to_dict()["servo_kwargs"],
            "train_config": cfg.to_dict(),
            "seed": self.seed,
            "n_envs": self.n_envs,
            "train_seeds": list(TRAIN_SEEDS),
            "validation_seeds": list(VALID_SEEDS),
            "command": command_line(),
        }

    def finish(
        self,
        wall: float,
        timesteps: int,
        config_path: str | Path | None,
        resume: str | Path | None,
    ) -> None:
        p, model = self.paths, self.model
        steps_run = int(model.num_timesteps) - self.start_steps
        self.save_checkpoint()  # the end state is resumable, whatever the checkpoint frequency
        meta = {
            **self.base_metadata(),
            "timesteps": int(model.num_timesteps),
            "wall_time_s": round(wall, 1),
            "steps_per_s": round(steps_run / wall, 1) if wall > 0 else None,
            "steps_this_run": steps_run,
            "resumed_from": None if resume is None else str(resume),
            "call": {
                "algo": self.algo,
                "env_id": self.env_id,
                "timesteps": timesteps,
                "seed": self.seed,
                "config_path": None if config_path is None else str(config_path),
                "n_envs": self.n_envs,
                "torch_threads": self.threads,
            },
            "run_dir": str(p.run_dir),
            "best_model": str(p.run_dir / "best" / "best_model.zip"),
            "versions": versions(),
            "feature_keys": list(self.venv.get_attr("features", [0])[0].keys),
        }
        ref = None
        if self.cfg.residual:
            qp = base_policy_return(self.env_id, self.cfg, self.cfg.n_eval_episodes)
            meta["qp_validation_return"] = qp
            ref = (f"base policy alone ({self.cfg.base_policy}, validation)", qp)
        self._save(meta, ref, resume)

    def _save(self, meta: dict[str, Any], ref: tuple[str, float] | None, resume: Any) -> None:
        p = self.paths
        self.written.append(p.model_zip)
        self.model.save(str(p.model_zip))
        self.written.append(metadata_path(p.model_zip))
        write_json(metadata_path(p.model_zip), meta)
        self.written.append(p.agent_zip)
        save_agent(self.model, p.out / f"{p.name}{AGENT_SUFFIX}", meta)  # pickle-free, to ship
        runs = [(p.monitor, self.start_steps)]
        evals = [p.run_dir / "eval" / "evaluations.npz"]
        if resume is not None:  # the curve of the run the checkpoint came from, before this one
            prev = Path(resume).parent.parent
            runs.insert(0, (prev / "monitor", 0))
            evals.insert(0, prev / "eval" / "evaluations.npz")
        self.written.append(p.curve_png)
        plot_curve(runs, evals, p.curve_png, f"{p.name} on {self.env_id}", ref)

    def close(self) -> None:
        for env in (self.venv, self.eval_env):
            if env is not None:
                env.close()


__all__ = ["TrainRun"]
