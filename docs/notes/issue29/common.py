"""Shared: the Panda's rigid groups, the body covers, the body-pair distances (spheres and MuJoCo geoms)."""
import numpy as np, mujoco
from cerg_gym.envs.cover import sphere_cover

ARM = ["panda_link0", "panda_link1", "panda_link2", "panda_link3", "panda_link4", "panda_link5", "panda_link6",
       "panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger"]
GROUP = {b: min(i, 7) for i, b in enumerate(ARM)}  # link7, the hand, the fingers (and a tool) are one rigid body


def task(name):
    if name == "wall":
        from cerg_gym.envs.wall_slide import PandaWallSlideEnv as E, TOOL_BODY, pm; link = pm.HAND_FRAME
    elif name == "push":
        from cerg_gym.envs.push import PandaPushEnv as E, pm
        from cerg_gym.envs.push_scene import TOOL_BODY; link = pm.FLANGE_FRAME
    else:
        from cerg_gym.envs.wipe import PandaWipeEnv as E, pm
        from cerg_gym.envs.wipe_scene import TOOL_BODY; link = pm.HAND_FRAME
    env = E(); env.reset(seed=0)
    return env, TOOL_BODY, link


class Covers:
    def __init__(self, env, tool, link, bodies=ARM):
        m = self.m = env.model; self.robot = env.safety_spec.robot
        self.bodies = list(bodies) + [tool]
        self.group = dict(GROUP); self.group[tool] = 7
        self.cover = {b: sphere_cover(m, bodies=(b,)) for b in bodies}
        self.cover[tool] = sphere_cover(m, bodies=(), tools={tool: link})
        self.geoms = {b: [int(g) for g in np.flatnonzero(m.geom_bodyid == m.body(b).id)
                          if m.geom_contype[g] or m.geom_conaffinity[g]] for b in self.bodies}
        self.points = [p for b in self.bodies for p, _ in self.cover[b]]
        self.radii = np.array([r for b in self.bodies for _, r in self.cover[b]])
        self.sl, k = {}, 0
        for b in self.bodies:
            self.sl[b] = slice(k, k + len(self.cover[b])); k += len(self.cover[b])
        self.layout = self.robot.point_layout(self.points)
        self.pairs = [(a, b) for i, a in enumerate(self.bodies) for b in self.bodies[i + 1:]
                      if abs(self.group[b] - self.group[a]) >= 2]
        self.d = mujoco.MjData(m)

    def sphere_distances(self, q):
        P = self.robot.positions(q, self.layout)
        out = {}
        for a, b in self.pairs:
            dist = (np.linalg.norm(P[self.sl[a]][:, None] - P[self.sl[b]][None], axis=-1)
                    - self.radii[self.sl[a]][:, None] - self.radii[self.sl[b]][None])
            out[(a, b)] = float(dist.min())
        return out

    def geom_distance(self, q, a, b, distmax=0.2):
        self.d.qpos[:7] = q; mujoco.mj_kinematics(self.m, self.d)
        return min(mujoco.mj_geomDistance(self.m, self.d, g1, g2, distmax, None)
                   for g1 in self.geoms[a] for g2 in self.geoms[b])
