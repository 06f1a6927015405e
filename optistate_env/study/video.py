"""Short GIFs of the robot trotting on each terrain, rendered offscreen with MuJoCo (EGL)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import mujoco

from optistate_env.sim.commands import paper_command_mode

__all__ = ["record_gif"]


def record_gif(
    path: str | Path,
    terrain: str = "flat",
    seconds: float = 4.0,
    seed: int = 0,
    fps: int = 15,
    size: tuple[int, int] = (256, 192),
    feedback: str = "kf",
) -> Path:
    """Trot for ``seconds`` (the MPC fed by ``feedback``) and write an animated GIF; a tracking
    camera follows the trunk from behind and to the side."""
    from PIL import Image  # Pillow (matplotlib's dependency), for GIFs only

    path = Path(path)
    env = gym.make(
        "OptiState/Estimation-v0",
        terrain=terrain,
        episode_seconds=seconds,
        feedback=feedback,
        command=paper_command_mode(terrain),
    )
    core = env.unwrapped
    obs, info = env.reset(seed=seed)
    world = core.world
    w, h = size
    model = world.model
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, w)
    model.vis.global_.offheight = max(model.vis.global_.offheight, h)
    renderer = mujoco.Renderer(model, height=h, width=w)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.elevation, cam.azimuth = 1.6, -20.0, 135.0
    every = max(1, round(1.0 / (fps * core.dt)))
    frames = []
    k = 0
    while True:
        if k % every == 0:
            cam.lookat[:] = info["true_state"][3:6]
            renderer.update_scene(world.data, camera=cam)
            for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
                renderer.scene.flags[flag] = False  # software GL: 10× faster without them
            frames.append(Image.fromarray(renderer.render()))
        obs, _, term, trunc, info = env.step(obs["kf_state"])
        k += 1
        if term or trunc:
            break
    renderer.close()
    env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(
        path,
        save_all=True,
        append_images=frames[1:],
        duration=int(1000 / fps),
        loop=0,
        optimize=True,
    )
    return path
