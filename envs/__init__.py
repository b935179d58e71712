"""MuJoCo contact tasks for the CERG filter, registered under the Gymnasium namespace ``cerg_gym/``.

Importing this package registers the tasks. Gymnasium 1.x no longer loads the ``gymnasium.envs`` entry-point
plugins by itself (the package still declares one, for tools that do), so, the Gymnasium 1.x ways::

    import gymnasium as gym
    import cerg_gym.envs

    gym.register_envs(cerg_gym.envs)          # says why the import is there; registration is the import
    env = gym.make("cerg_gym/TwoLinkWall-v0")

    env = gym.make("cerg_gym.envs:cerg_gym/TwoLinkWall-v0")   # or: Gymnasium imports the module itself

``cerg_gym.make`` loads the tasks for you. A bare ``gym.make("cerg_gym/...")`` before the import raises
Gymnasium's ``NamespaceNotFound``.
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
