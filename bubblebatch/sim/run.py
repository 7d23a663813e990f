"""The simulation: clock, substeps, schedules and writers around the model's stages.

Substeps are CFL-adaptive and land exactly on frame boundaries; the time at the end of frame f is
(f - frame_start) / fps, set exactly rather than accumulated. A frame that needs more than
solver.max_substeps says so in the log and in stats.jsonl (stability is never traded for the cap).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io import checkpoint, rundir
from ..model.stage import ChecksFinite, KeepsOwnArrays
from ..model.state import Clock, SimState, next_substep
from ..bubbles.emit import new_emitter_states
from .outputs import FrameWriter
from .plan import build_stages, stage_plan
from .progress import Progress

log = logging.getLogger("bubblebatch")


class StopRequested:
    """Set by SIGINT/SIGTERM; the loop stops at the next substep boundary after writing a checkpoint."""

    def __init__(self):
        self.signal: int | None = None

    def __call__(self, signum, _frame):
        self.signal = signum

    def install(self):
        if threading.current_thread() is not threading.main_thread():
            return  # signals reach only the main thread (a Dask worker runs a wedge variant in another)
        self._old = {s: signal.signal(s, self) for s in (signal.SIGINT, signal.SIGTERM)}

    def uninstall(self):
        for s, h in getattr(self, "_old", {}).items():
            signal.signal(s, h)


class SimulationDiverged(RuntimeError):
    pass


def initial_state(cfg: dict) -> SimState:
    return SimState(clock=Clock(frame=cfg["shot"]["frame_start"], time=0.0),
                    emitters=new_emitter_states(cfg["shot"]["seed"], len(cfg["emitters"])))


def frame_end_time(cfg: dict, frame: int) -> float:
    return (frame - cfg["shot"]["frame_start"]) / cfg["shot"]["fps"]


@dataclass
class RunResult:
    state: str          # done | stopped | failed
    frame: int
    checkpoint: Path | None


class Simulation:
    def __init__(self, shot, run_dir: Path, state: SimState, *, progress: Progress | None = None):
        self.shot = shot
        self.cfg = shot.cfg
        self.run_dir = Path(run_dir)
        self.state = state
        self.plan = stage_plan(self.cfg)
        self.stages = build_stages(self.cfg, self.plan, state)
        self.writer = FrameWriter(shot, self.run_dir, self.stages)
        self.progress = progress or Progress(enabled=False)
        self.stop = StopRequested()
        self.last_checkpoint: Path | None = None

    def built_targets(self) -> list | None:
        """The target shapes the bubble stage built (control.targets.Target, in the shot's order), if any."""
        for s in self.stages:
            for term in getattr(s, "terms", ()):
                if term.name == "targets":
                    return term.targets
        return None

    # -- schedules -----------------------------------------------------------------------------------------
    def sync_state(self) -> None:
        """Stages that keep their own working arrays (the water solver) put them into the state."""
        for s in self.stages:
            if isinstance(s, KeepsOwnArrays):
                s.sync_state(self.state)

    def _checkpoint(self) -> Path:
        self.sync_state()
        out = self.cfg["output"]
        path = checkpoint.write_checkpoint(self.run_dir / "checkpoints", self.state, self.shot, out["compression"])
        checkpoint.prune_checkpoints(self.run_dir / "checkpoints", out["checkpoints_keep"])
        self.last_checkpoint = path
        return path

    def _status(self, state: str, frame_end: int, eta: float | None):
        rundir.write_status(self.run_dir, state=state, shot=self.shot.name, frame=self.state.clock.frame,
                            frame_start=self.cfg["shot"]["frame_start"], frame_end=frame_end,
                            time=self.state.clock.time, particles=len(self.state.particles),
                            eta_s=None if eta is None else round(eta, 1),
                            last_checkpoint=self.last_checkpoint.name if self.last_checkpoint else None)

    # -- the loop --------------------------------------------------------------------------------------------
    def run(self, frame_end: int, stats: rundir.StatsLog) -> RunResult:
        st, cfg = self.state, self.cfg
        solver = cfg["solver"]
        every = cfg["output"]["checkpoint_every"]
        frame_walls: list[float] = []
        self.stop.install()
        try:
            self._status("running", frame_end, None)
            self.progress.start(st.clock.frame, frame_end)
            while st.clock.frame < frame_end:
                frame = st.clock.frame + 1
                t_end = frame_end_time(cfg, frame)
                wall0 = time.perf_counter()
                dt_min, dt_max, warned = math.inf, 0.0, False
                while st.clock.time < t_end:
                    if self.stop.signal is not None:
                        ck = self._checkpoint()
                        self._status("stopped", frame_end, None)
                        log.warning("stopped by %s at frame %d, substep %d; checkpoint %s",
                                    signal.Signals(self.stop.signal).name, st.clock.frame, st.clock.substep, ck.name)
                        return RunResult("stopped", st.clock.frame, ck)
                    for s in self.stages:
                        s.prepare(st)
                    dt = min([s.max_dt(st) for s in self.stages], default=math.inf)
                    remaining = t_end - st.clock.time
                    left = max(solver["min_substeps"] - st.clock.frame_substeps, 1)
                    dt, last = next_substep(min(dt, remaining / left), remaining)
                    for s in self.stages:
                        s.step(st, dt)
                    st.clock.time = t_end if last else st.clock.time + dt
                    st.clock.substep += 1
                    st.clock.frame_substeps += 1
                    st.clock.dt = dt
                    dt_min, dt_max = min(dt_min, dt), max(dt_max, dt)
                    if st.clock.frame_substeps > solver["max_substeps"] and not warned:
                        warned = True
                        log.warning("frame %d needs more than solver.max_substeps = %d substeps (dt %.3g s)",
                                    frame, solver["max_substeps"], dt)
                    self.progress.substep(frame, st.clock.frame_substeps, len(st.particles))
                self._check_finite(frame)
                substeps = st.clock.frame_substeps
                st.clock.frame = frame
                st.clock.frame_substeps = 0
                t_write = time.perf_counter()
                self.writer.write(st)
                wall = {"write": time.perf_counter() - t_write}
                record = {"frame": frame, "time": st.clock.time, "substeps": substeps,
                          "substep_limit_exceeded": warned,
                          "dt_min": dt_min if substeps else None, "dt_max": dt_max if substeps else None,
                          "particles": len(st.particles), "max_speed": self._max_speed(),
                          # air bookkeeping since the start: emitted = particles (alive) + burst
                          "emitted_particles": st.counters.emitted_particles,
                          "burst_particles_total": st.counters.burst_particles}
                for s in self.stages:
                    fs = s.frame_stats(st)
                    wall.update({f"{s.name}.{k}": round(v, 6) for k, v in fs.pop("wall", {}).items()})
                    record.update(fs)
                if frame % every == 0 or frame == frame_end:
                    t_ck = time.perf_counter()
                    self._checkpoint()
                    wall["checkpoint"] = time.perf_counter() - t_ck
                frame_walls.append(time.perf_counter() - wall0)
                record["wall"] = {k: round(v, 6) for k, v in wall.items()}
                record["wall_frame"] = round(frame_walls[-1], 6)
                stats.append(record)
                eta = float(np.median(frame_walls[-10:])) * (frame_end - frame)
                self._status("running" if frame < frame_end else "done", frame_end, eta)
                self.progress.frame(frame, substeps, len(st.particles), eta)
            self._status("done", frame_end, 0.0)
            return RunResult("done", st.clock.frame, self.last_checkpoint)
        except SimulationDiverged:
            self._status("failed", frame_end, None)  # no final checkpoint of a diverged state
            raise
        finally:
            self.progress.close()
            self.stop.uninstall()

    def _max_speed(self) -> float:
        v = self.state.particles.v
        return float(np.sqrt(np.einsum("ij,ij->i", v, v).max())) if len(v) else 0.0

    def _check_finite(self, frame: int) -> None:
        p = self.state.particles
        if len(p) and not (np.isfinite(p.x).all() and np.isfinite(p.v).all()):
            raise SimulationDiverged(f"frame {frame}: particle positions or velocities became NaN/Inf")
        for s in self.stages:
            if isinstance(s, ChecksFinite) and not s.finite():
                raise SimulationDiverged(f"frame {frame}: the {s.name} state became NaN/Inf")
