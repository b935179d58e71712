"""Which rigid groups of the Panda (with the wall slide's probe) come near each other within the joint range:
MuJoCo geom distance (mj_geomDistance, convex hulls) against the sphere cover's distance."""
import sys, time, json, numpy as np, mujoco
from cerg_gym.envs.wall_slide import PandaWallSlideEnv
from cerg_gym.envs.cover import sphere_cover

N = int(sys.argv[1]) if len(sys.argv) > 1 else 200
SEED = int(sys.argv[2]) if len(sys.argv) > 2 else 0
env = PandaWallSlideEnv(); env.reset(seed=0)
m = env.model; d = mujoco.MjData(m); robot = env.safety_spec.robot
# rigid groups: link7 carries link8, the hand, the fingers and the probe (no joint between them)
GROUPS = {0: ["panda_link0"], 1: ["panda_link1"], 2: ["panda_link2"], 3: ["panda_link3"], 4: ["panda_link4"],
          5: ["panda_link5"], 6: ["panda_link6"], 7: ["panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger", "probe"]}
geoms = {g: [int(x) for b in names for x in np.flatnonzero(m.geom_bodyid == m.body(b).id)] for g, names in GROUPS.items()}
# sphere covers per body (for the body-level pair list) and per group
def cover_of(body):
    if body == "probe":
        return sphere_cover(m, bodies=(), tools={"probe": "panda_hand"})
    return sphere_cover(m, bodies=(body,))
body_cover = {b: cover_of(b) for names in GROUPS.values() for b in names}
bodies = [b for names in GROUPS.values() for b in names]
group_of = {b: g for g, names in GROUPS.items() for b in names}
pairs = [(a, b) for i, a in enumerate(bodies) for b in bodies[i + 1:] if group_of[b] - group_of[a] >= 2]
body_geoms = {b: [int(x) for x in np.flatnonzero(m.geom_bodyid == m.body(b).id)] for b in bodies}
points = [p for b in bodies for p, _ in body_cover[b]]
radii = np.array([r for b in bodies for _, r in body_cover[b]])
slices, k = {}, 0
for b in bodies:
    slices[b] = slice(k, k + len(body_cover[b])); k += len(body_cover[b])
layout = robot.point_layout(points)
lower, upper = robot.q_lower, robot.q_upper
rng = np.random.default_rng(SEED)
Q = rng.uniform(lower, upper, size=(N, robot.n))
geo = np.full((N, len(pairs)), np.inf); sph = np.full((N, len(pairs)), np.inf)
t = time.time()
for s, q in enumerate(Q):
    d.qpos[:] = q; mujoco.mj_kinematics(m, d)
    P = robot.positions(q, layout)
    for j, (a, b) in enumerate(pairs):
        A, B = P[slices[a]], P[slices[b]]
        dist = np.linalg.norm(A[:, None] - B[None], axis=-1) - radii[slices[a]][:, None] - radii[slices[b]][None]
        sph[s, j] = dist.min()
        if sph[s, j] < 0.10:  # geoms lie inside their spheres: the geom distance is >= the sphere distance
            geo[s, j] = min(mujoco.mj_geomDistance(m, d, g1, g2, 0.10, None) for g1 in body_geoms[a] for g2 in body_geoms[b])
print(f"{N} samples, {time.time() - t:.1f} s", file=sys.stderr)
rows = []
for j, (a, b) in enumerate(pairs):
    gmin, smin = geo[:, j].min(), sph[:, j].min()
    rows.append(dict(a=a, b=b, apart=group_of[b] - group_of[a], geom_min=float(gmin), sphere_min=float(smin),
                     geom_lt_2cm=int((geo[:, j] < 0.02).sum()), geom_lt_0=int((geo[:, j] < 0).sum()),
                     sphere_lt_2cm=int((sph[:, j] < 0.02).sum()), sphere_lt_0=int((sph[:, j] < 0).sum())))
rows.sort(key=lambda r: r["geom_min"])
for r in rows:
    print(f"{r['a']:18s} {r['b']:18s} {r['apart']} geom_min {r['geom_min']*100:7.2f} cm  sphere_min {r['sphere_min']*100:7.2f} cm"
          f"  geom<2cm {r['geom_lt_2cm']:4d} geom<0 {r['geom_lt_0']:4d}  sph<2cm {r['sphere_lt_2cm']:4d} sph<0 {r['sphere_lt_0']:4d}")
anybad = (geo < 0).any(axis=1)
print("configs with any geom penetration:", int(anybad.sum()), "of", N, "; with >=1 cm:", int((geo < -0.01).any(axis=1).sum()))
print("configs with any sphere overlap (all listed pairs):", int((sph < 0).any(axis=1).sum()))
np.savez(f"/tmp/selfcol/pairs_{N}_{SEED}.npz", Q=Q, geo=geo, sph=sph, pairs=np.array(pairs))
json.dump(rows, open(f"/tmp/selfcol/pairs_{N}_{SEED}.json", "w"), indent=1)
