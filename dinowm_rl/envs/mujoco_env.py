"""What every MuJoCo-simulated env shares: an exact ``qpos``/``qvel`` state and an offscreen renderer.

:class:`MujocoGoalEnv` is a :class:`~dinowm_rl.envs.base.GoalEnv` whose state is ``[qpos, qvel]``.
The state is exact: ``set_state`` clears the simulator's history, warm starts of the contact solver
are off, and :meth:`MujocoGoalEnv._keep_observed_precision` rounds positions and velocities to
float32 after every control step, so the frame and the future of a state depend on the observed
``state`` only. Frames come from a :class:`mujoco.Renderer` at ``render_size``, made on the first
render (so a process can fork before it) and freed by ``close``.
"""
from __future__ import annotations

import os

# headless rendering; torchrl usually imported mujoco already, see use_egl_if_asked
os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from dinowm_rl.envs.base import GoalEnv  # noqa: E402


class MujocoGoalEnv(GoalEnv):
    """A GoalEnv over one ``mujoco.MjModel``; subclasses call :meth:`_use_model` in ``__init__``
    (before ``_finish_init``), set ``_camera`` (a camera name or ``mujoco.MjvCamera``), and step with
    ``mujoco.mj_step`` followed by :meth:`_keep_observed_precision`."""

    _camera: str | mujoco.MjvCamera

    def _use_model(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_WARMSTART  # no hidden solver state
        self.data = mujoco.MjData(self.model)
        self._renderer: mujoco.Renderer | None = None  # made on the first render (fork-safe)

    # ----------------------------------------------------------------- state
    def get_state(self) -> np.ndarray:
        """``[qpos, qvel]``, float32."""
        return np.concatenate([self.data.qpos, self.data.qvel]).astype(np.float32)

    def set_state(self, state) -> None:
        """Put the simulator in ``state`` = ``[qpos, qvel]``, with no memory of earlier steps."""
        s = self._state_array(state).astype(np.float32).astype(np.float64)  # the observable precision
        nq = self.model.nq
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = s[:nq]
        self.data.qvel[:] = s[nq:]
        mujoco.mj_forward(self.model, self.data)

    def _keep_observed_precision(self) -> None:
        """Round ``qpos``/``qvel`` to the float32 that ``get_state`` shows, and bring the frame's
        kinematics up to date; the last line of every control step."""
        self.data.qpos[:] = self.data.qpos.astype(np.float32)
        self.data.qvel[:] = self.data.qvel.astype(np.float32)
        mujoco.mj_forward(self.model, self.data)

    # ---------------------------------------------------------------- frames
    def render(self) -> np.ndarray:
        """The current frame from ``_camera``, uint8 (render_size, render_size, 3)."""
        if self._renderer is None:
            self._renderer = make_renderer(self.model, self.render_size)
        self._renderer.update_scene(self.data, camera=self._camera)
        return self._renderer.render()

    def _free_renderer(self) -> None:
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Free the GL context of the renderer (a new one is made if the env renders again)."""
        self._free_renderer()
        super().close(raise_if_closed=raise_if_closed)

    def __del__(self):
        self._free_renderer()
        super().__del__()


def make_renderer(model: mujoco.MjModel, size: int) -> mujoco.Renderer:
    """An offscreen renderer of ``size`` x ``size`` px without shadows, reflections or skybox
    (unseen from above, and on the software GL of CPU machines they cost several times the rest)."""
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), size)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), size)
    use_egl_if_asked()
    renderer = mujoco.Renderer(model, height=size, width=size)
    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
        renderer.scene.flags[flag] = 0
    return renderer


def use_egl_if_asked() -> None:
    """Give ``mujoco.Renderer`` EGL contexts when ``MUJOCO_GL=egl`` but mujoco picked another backend.

    mujoco reads ``MUJOCO_GL`` once, when first imported, and torchrl imports it before this module
    can set the variable; without this, a headless process would get GLFW contexts, which need a
    display.
    """
    from mujoco.rendering.classic import gl_context

    if os.environ.get("MUJOCO_GL", "").lower() == "egl" and getattr(gl_context, "GLContext", None) is not None:
        if gl_context.GLContext.__module__ != "mujoco.egl":
            from mujoco.egl import GLContext

            gl_context.GLContext = GLContext
