import numpy as np, cerg_gym, sys, json
import cerg_gym.envs
from cerg_gym.envs.policies import scripted_policy
out = {}
for t in ("TwoLinkWall", "PandaWallSlide", "PandaWipe", "PandaPush"):
    for mode in ("cerg", "erg"):
        env = cerg_gym.make(f"cerg_gym/{t}-v0", filter=mode, observe_reference=False, normalize_actions=False)
        policy = scripted_policy(env); obs, _ = env.reset(seed=0)
        first = done = None; vs = []; k = 0; vmax = 0.0
        while True:
            obs, r, term, trunc, info = env.step(np.asarray(policy(obs), float))
            vs.append(info["cerg"]["v"])
            s = info["safety"]
            if s["in_contact"] and first is None: first = k
            if s["in_contact"]: vmax = max(vmax, s["energy_in_contact"])
            if info.get("is_success") and done is None: done = k
            k += 1
            if term or trunc: break
        out[f"{t}/{mode}"] = dict(first_contact=first, done=done, steps=k, max_V_contact=round(vmax, 4), v_sum=float(np.sum(np.abs(vs))))
        print(t, mode, out[f"{t}/{mode}"], flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=1)
