"""The issue's two references held 800 steps on PandaWallSlide-v0 under CERG from reset(seed=3611): the plant's
geom distances of the candidate pairs (mj_geomDistance), the sphere cover's, and info["safety"]; and how many
predictions (kernel rows) each tick integrates."""
import sys, time, json, numpy as np, mujoco
sys.path.insert(0, "/tmp/selfcol")
import cerg_gym
from cerg_gym.prediction import chain_kernel
from common import Covers

REFS = {"r1": [0.0961, -0.4124, -1.3922, -2.8979, -0.5467, 1.6306, 0.2195],
        "r2": [-2.7335, 0.4452, 1.3744, -0.2553, -1.11, 0.3923, -0.4821]}
rows_count = [0, 0]
_orig = chain_kernel.rollout_batch
def counting(params, qs, *a, **k):
    rows_count[0] += 1; rows_count[1] += qs.shape[0]
    return _orig(params, qs, *a, **k)
chain_kernel.rollout_batch = counting
import cerg_gym.prediction.chain as chain_mod
chain_mod.chain_kernel.rollout_batch = counting
steps = int(sys.argv[1]) if len(sys.argv) > 1 else 800
out = {}
for name, r in REFS.items():
    env = cerg_gym.make("cerg_gym/PandaWallSlide-v0", filter="cerg", observe_reference=False, normalize_actions=False)
    env.reset(seed=3611)
    base = env.unwrapped
    c = Covers(base, "probe", "panda_hand")
    m, d = base.model, base.data
    r = np.array(r)
    rows_count[:] = [0, 0]
    first = {}; worst = {}; cost = 0.0; hard = 0.0; undecl = False; t = time.time()
    sph_min = np.inf
    for k in range(steps):
        obs, rew, term, trunc, info = env.step(r)
        s = info["safety"]; cost += float(info.get("cost", 0.0)); hard = max(hard, s["hard_violation"]); undecl |= bool(s["undeclared_contact"])
        q = d.qpos[:7].copy()
        sd = c.sphere_distances(q)
        sph_min = min(sph_min, min(sd.values()))
        for (a, b), v in sd.items():
            if v < 0.05:
                g = min(mujoco.mj_geomDistance(m, d, g1, g2, 0.1, None) for g1 in c.geoms[a] for g2 in c.geoms[b])
                worst[(a, b)] = min(worst.get((a, b), np.inf), g)
                if g < 0 and (a, b) not in first:
                    first[(a, b)] = dict(step=k, V=float(s["energy"]), speed=float(np.abs(d.qvel[:7]).max()), depth=g)
        if term or trunc:
            break
    elapsed = time.time() - t
    deepest = sorted(worst.items(), key=lambda kv: kv[1])[:5]
    print(name, f"{k+1} steps {elapsed:.1f} s; kernel calls {rows_count[0]}, rows {rows_count[1]} ({rows_count[1]/(k+1):.2f} per step)")
    print("  cost", cost, "hard_violation", hard, "undeclared", undecl, "final q", np.round(q, 3))
    print("  deepest geom distances [cm]:", [(a[6:] + "-" + b.replace("panda_", ""), round(v * 100, 2)) for (a, b), v in deepest])
    print("  first entries:", {f"{a[6:]}-{b.replace('panda_','')}": {kk: round(vv, 3) for kk, vv in v.items()} for (a, b), v in first.items()})
    print("  smallest sphere-cover distance over the run [cm]:", round(sph_min * 100, 2))
    out[name] = dict(deepest=[(a, b, v) for (a, b), v in deepest], first={f"{a}|{b}": v for (a, b), v in first.items()},
                     cost=cost, hard=hard, undeclared=undecl, rows_per_step=rows_count[1] / (k + 1))
json.dump(out, open("/tmp/selfcol/counterexample.json", "w"), indent=1, default=float)
