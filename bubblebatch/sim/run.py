"""The simulation: clock, substeps, schedules and writers around the model's stages.

Substeps are CFL-adaptive and land exactly on frame boundaries; the time at the end of frame f is
(f - frame_start) / fps, set exactly rather than accumulated. The substep guard (guard.py) stops a
frame whose time step collapses; a frame that diverges is redone from the last good frame, kept in
memory, with the CFL numbers halved, and the run fails only after solver.retries redos. Whatever ends
a run leaves status.json saying so, with the reason.
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import GuardStopped, RunFailed
from ..io import checkpoint, manifest, rundir
from ..io.atomic import write_failure
from ..model.stage import KeepsOwnArrays, Subcycles
from ..model.state import Clock, SimState, next_substep
from ..bubbles.emit import new_emitter_states
from .outputs import FrameWriter
from .plan import build_stages, stage_plan
from ..warmup import warm_for_shot
from .guard import FrameDiverged, SubstepGuard
from .progress import Progress

log = logging.getLogger("bubblebatch")


class StopRequested:
    """Set by SIGINT/SIGTERM, or due at a wall-clock deadline (``time.monotonic()`` seconds, the
    ``--time-limit`` of simulate/resume): the loop stops at the next substep boundary after writing a
    checkpoint, as a farm's job limit would kill it, but resumable."""

    def __init__(self, deadline: float | None = None, limit_s: float | None = None):
        self.signal: int | None = None
        self.deadline, self.limit_s = deadline, limit_s

    @classmethod
    def after(cls, limit_s: float | None) -> "StopRequested":
        """Due ``limit_s`` wall seconds from now (never, for None)."""
        return cls(None if limit_s is None else time.monotonic() + limit_s, limit_s)

    def __call__(self, signum, _frame):
        self.signal = signum

    def reason(self) -> str | None:
        """Why the loop must stop now, or None."""
        if self.signal is not None:
            return f"stopped by {signal.Signals(self.signal).name}"
        if self.deadline is not None and time.monotonic() >= self.deadline:
            return f"stopped at the wall-clock limit (--time-limit {self.limit_s:g} s)"
        return None

    def install(self):
        if threading.current_thread() is not threading.main_thread():
            return  # signals reach only the main thread (a Dask worker runs a wedge variant in another)
        self._old = {s: signal.signal(s, self) for s in (signal.SIGINT, signal.SIGTERM)}

    def uninstall(self):
        for s, h in getattr(self, "_old", {}).items():
            signal.signal(s, h)


class SimulationDiverged(RunFailed):
    """A frame stayed non-finite or too fast through solver.retries redos (exit code EXIT_FAILED)."""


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
    def __init__(self, shot, run_dir: Path, state: SimState, *, progress: Progress | None = None,
                 good: SimState | None = None, stop: StopRequested | None = None):
        """``good``: the last whole frame before ``state``, when ``state`` is in the middle of a frame (a
        resume from a checkpoint that a signal wrote): a retry of this frame starts from it. ``stop``
        carries a wall-clock deadline, if the run has one."""
        self.shot = shot
        self.cfg = shot.cfg
        self.run_dir = Path(run_dir)
        self.plan = stage_plan(self.cfg)
        self.guard = SubstepGuard(self.cfg["solver"], self.cfg["bubbles"]["min_particles"])
        # kernels Numba's cache lacks, compiled in parallel processes; beside the water, and without air
        # particles yet, the bubbles' wait for the first (the bubble stage's on_first_particles)
        self._bubbles_unwarmed = len(state.particles) == 0 and any(e.stage == "water" and e.runs for e in self.plan)
        warm_for_shot(self.cfg, self.plan, bubbles=False if self._bubbles_unwarmed else None)
        self._build(state)
        self.good = good if good is not None else self._snapshot()  # the last good frame, kept in memory
        self.progress = progress or Progress(enabled=False)
        self.stop = stop or StopRequested()
        self.last_checkpoint: Path | None = None
        self.frame_end = self.cfg["shot"]["frame_end"]

    def _build(self, state: SimState) -> None:
        """The stages (and the writer, which reads the grid stages) over ``state``, as a resume builds them."""
        self.state = state
        self.stages = build_stages(self.cfg, self.plan, state)
        self.writer = FrameWriter(self.shot, self.run_dir, self.stages)
        for s in self.stages:
            if isinstance(s, Subcycles):
                s.control = self.guard
            if self._bubbles_unwarmed and hasattr(s, "on_first_particles"):
                s.on_first_particles = self._warm_bubbles

    def _warm_bubbles(self) -> None:
        """The bubbles' kernels, compiled ahead as the first air particles come."""
        if self._bubbles_unwarmed:
            self._bubbles_unwarmed = False
            warm_for_shot(self.cfg, self.plan, bubbles=True)

    def _snapshot(self) -> SimState:
        """A copy of the state, the stages' own arrays synced into it. Those fresh copies are shared by the
        state and the snapshot (only a checkpoint reads them; a retry builds its stages from a copy)."""
        before = dict(self.state.stage_state)
        self.sync_state()
        fresh = {k for k, v in self.state.stage_state.items() if before.get(k) is not v}
        return self.state.copy(share=fresh)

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

    def _write_checkpoint(self, state: SimState, keep: int | None = None) -> Path:
        out = self.cfg["output"]
        folder = self.run_dir / "checkpoints"
        manifest.record(self.run_dir, [folder / checkpoint.checkpoint_name(state)])
        path = checkpoint.write_checkpoint(folder, state, self.shot, out["compression"])
        checkpoint.prune_checkpoints(folder, max(out["checkpoints_keep"], keep or 1))
        self.last_checkpoint = path
        return path

    def _checkpoint(self, keep: int | None = None) -> Path:
        self.sync_state()
        return self._write_checkpoint(self.state, keep)

    def _checkpoint_good(self) -> Path | None:
        """A checkpoint of the last good frame (unless it is the newest already); on a refused write, the
        newest there is."""
        name = checkpoint.checkpoint_name(self.good)
        if self.last_checkpoint is not None and self.last_checkpoint.name == name and self.last_checkpoint.exists():
            return self.last_checkpoint
        try:
            return self._write_checkpoint(self.good)
        except OSError as err:
            if write_failure(err) is None:
                raise
            log.debug("could not checkpoint frame %d (%s)", self.good.clock.frame, write_failure(err))
            return self.last_checkpoint

    def _status(self, state: str, eta: float | None, reason: str | None = None, at: SimState | None = None) -> None:
        """status.json: ``state`` at frame ``at`` (default: the current state); ``reason`` ends a run."""
        st = at or self.state
        fields = dict(state=state, shot=self.shot.name, frame=st.clock.frame,
                      frame_start=self.cfg["shot"]["frame_start"], frame_end=self.frame_end,
                      time=st.clock.time, particles=len(st.particles),
                      eta_s=None if eta is None else round(eta, 1),
                      last_checkpoint=self.last_checkpoint.name if self.last_checkpoint else None)
        if reason is not None:
            fields["reason"] = reason
        rundir.write_status(self.run_dir, last_word=reason is not None, **fields)

    # -- the loop --------------------------------------------------------------------------------------------
    def run(self, frame_end: int, stats: rundir.StatsLog, write_first: bool = False) -> RunResult:
        """Run to ``frame_end``; ``write_first``: write the outputs of the frame the state is at first."""
        cfg = self.cfg
        every = cfg["output"]["checkpoint_every"]
        retries = cfg["solver"]["retries"]
        self.frame_end = frame_end
        frame_walls: list[float] = []
        self.stop.install()
        try:
            self._status("running", None)
            if write_first:
                self.writer.write(self.state)
            self.progress.start(self.state.clock.frame, frame_end)
            while self.state.clock.frame < frame_end:
                frame = self.state.clock.frame + 1
                wall0 = time.perf_counter()
                redone: list[str] = []  # why each earlier try of this frame was thrown away
                while True:
                    try:
                        advanced = self._advance(frame, 0.5 ** len(redone))
                        if advanced is None:
                            return self._stopped()
                        self.guard.check_frame(self.state, self.stages)
                        break
                    except FrameDiverged as err:
                        redone.append(str(err))
                        if len(redone) > retries:
                            raise self._diverged(err, len(redone) - 1) from None
                        log.warning("%s; redoing it from frame %d with the CFL numbers x%g (retry %d of %d)", err,
                                    self.good.clock.frame, 0.5 ** len(redone), len(redone), retries)
                        self._build(self.good.copy())
                st = self.state
                substeps, dt_min, dt_max = advanced
                st.clock.frame = frame
                st.clock.frame_substeps = 0
                t_write = time.perf_counter()
                self.writer.write(st)
                wall = {"write": time.perf_counter() - t_write}
                record = {"frame": frame, "time": st.clock.time, "substeps": substeps,
                          "substep_limit_exceeded": self.guard.exceeded is not None,
                          "dt_min": dt_min if substeps else None, "dt_max": dt_max if substeps else None,
                          "particles": len(st.particles), "max_speed": self._max_speed(),
                          # air bookkeeping since the start: emitted = particles (alive) + burst
                          "emitted_particles": st.counters.emitted_particles,
                          "burst_particles_total": st.counters.burst_particles, "retries": len(redone)}
                if redone:
                    record.update(retry_reasons=redone, dt_scale=0.5 ** len(redone))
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
                self._status("running" if frame < frame_end else "done", eta)
                self.progress.frame(frame, substeps, len(st.particles), eta)
                self.good = self._snapshot()
            self._status("done", 0.0)
            return RunResult("done", self.state.clock.frame, self.last_checkpoint)
        except GuardStopped as err:
            ck = self._checkpoint_good()
            msg = f"{err}; stopped at frame {self.good.clock.frame}, checkpointed ({ck.name if ck else 'none'})"
            self._status("stopped", None, reason=msg, at=self.good)
            raise GuardStopped(msg) from None
        except RunFailed as err:
            self._status("failed", None, reason=str(err), at=self.good)
            raise
        except OSError as err:
            why = write_failure(err)
            if why is None:
                self._status("failed", None, reason=f"unexpected {err.__class__.__name__}: {err}", at=self.good)
                raise
            where = Path(getattr(err, "final_path", None) or err.filename or "an output")
            with contextlib.suppress(ValueError):
                where = where.relative_to(self.run_dir)
            ck = self._checkpoint_good()
            msg = (f"{self.run_dir}: cannot write {where} ({why}); stopped at frame {self.good.clock.frame}, "
                   f"last good checkpoint {ck.name if ck else 'none'}")
            self._status("failed", None, reason=msg, at=self.good)
            raise RunFailed(msg) from None
        except Exception as err:
            self._status("failed", None, reason=f"unexpected {err.__class__.__name__}: {err}", at=self.good)
            raise
        finally:
            self.progress.close()
            self.stop.uninstall()

    def _advance(self, frame: int, dt_scale: float) -> tuple[int, float, float] | None:
        """Substeps to the end of ``frame`` with the stability limits scaled by ``dt_scale``; returns
        (substeps, dt_min, dt_max), or None when a signal or the deadline asks to stop."""
        st, solver = self.state, self.cfg["solver"]
        t_end = frame_end_time(self.cfg, frame)
        self.guard.start_frame(frame, dt_scale)
        dt_min, dt_max = math.inf, 0.0
        while st.clock.time < t_end:
            if self.stop.reason() is not None:
                return None
            for s in self.stages:
                s.prepare(st)
            limit, who = min(((s.max_dt(st), s.name) for s in self.stages), default=(math.inf, ""))
            limit *= dt_scale
            self.guard.loop_substep(st.clock.frame_substeps + 1, limit, who)
            remaining = t_end - st.clock.time
            left = max(solver["min_substeps"] - st.clock.frame_substeps, 1)
            dt, last = next_substep(min(limit, remaining / left), remaining)
            for s in self.stages:
                s.step(st, dt)
            st.clock.time = t_end if last else st.clock.time + dt
            st.clock.substep += 1
            st.clock.frame_substeps += 1
            st.clock.dt = dt
            dt_min, dt_max = min(dt_min, dt), max(dt_max, dt)
            self.guard.check_substep(st, self.stages)
            self.progress.substep(frame, st.clock.frame_substeps, len(st.particles))
        return st.clock.frame_substeps, dt_min, dt_max

    def _stopped(self) -> RunResult:
        st = self.state
        keep = None
        if st.clock.frame_substeps:  # mid-frame: the frame a retry of this one starts from is kept beside it
            self._checkpoint_good()
            keep = 2
        ck = self._checkpoint(keep)
        why = self.stop.reason()
        self._status("stopped", None, reason=why)
        log.warning("%s at frame %d, substep %d; checkpoint %s", why, st.clock.frame, st.clock.substep, ck.name)
        return RunResult("stopped", st.clock.frame, ck)

    def _diverged(self, err: FrameDiverged, retried: int) -> SimulationDiverged:
        ck = self._checkpoint_good()
        tries = (f"after {retried} retr{'y' if retried == 1 else 'ies'} with the CFL numbers down to "
                 f"x{0.5 ** retried:g}" if retried else "with no retry (solver.retries = 0)")
        return SimulationDiverged(f"{err}, {tries}; stopped at frame {self.good.clock.frame}, checkpointed "
                                  f"({ck.name if ck else 'none'})")

    def _max_speed(self) -> float:
        v = self.state.particles.v
        return float(np.sqrt(np.einsum("ij,ij->i", v, v).max())) if len(v) else 0.0
