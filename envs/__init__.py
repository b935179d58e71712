"""MuJoCo contact tasks for the CERG filter, registered under the Gymnasium namespace ``cerg_gym/``.

Registration runs through the ``gymnasium.envs`` entry point (``register_envs``), so
``gymnasium.make("cerg_gym/TwoLinkWall-v0")`` works right after installing the package.
"""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {
    "cerg_gym/TwoLinkWall-v0": ("cerg_gym.envs.two_link:TwoLinkWallEnv", 2500),  # 25 s
    "cerg_gym/PandaWallSlide-v0": ("cerg_gym.envs.wall_slide:PandaWallSlideEnv", 1000),  # 10 s
    "cerg_gym/PandaWipe-v0": ("cerg_gym.envs.wipe:PandaWipeEnv", 3000),  # 30 s
    "cerg_gym/PandaPush-v0": ("cerg_gym.envs.push:PandaPushEnv", 1000),  # 10 s
}


def register_envs() -> None:
    """Register every task once (idempotent)."""
    for env_id, (entry_point, max_steps) in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps)


register_envs()
