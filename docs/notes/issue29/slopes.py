"""The sublevel slopes of a body pair's clearance: s_a + s_b (the law's point_offset_slopes, any law) against the
relative bound through the joints between the two bodies only (JointPD's Cauchy-Schwarz over those joints)."""
import sys, numpy as np
sys.path.insert(0, "/tmp/selfcol")
from common import task, Covers
env, tool, link = task("wall")
c = Covers(env, tool, link); robot = c.robot; law = env.safety_spec.law
kp = np.broadcast_to(law.gains(robot)[0], (robot.n,))
s = law.point_offset_slopes(robot, c.points)
reach = robot.points_reach(c.points)  # (P, n)
CLEAR, SCALE = 0.01, 0.05
q0 = np.asarray(env.start_configuration); dist0 = c.sphere_distances(q0)
print("E_c reference: 0.16-0.18 J on the wall slide and the wipe (docs/contact.md)")
rows = []
for a, b in c.pairs:
    ga, gb = c.group[a], c.group[b]
    lo, hi = (a, b) if ga < gb else (b, a)
    jl = min(ga, gb)  # joints jl+1 .. jh move the far body relative to the near one (joint k has index k-1)
    jh = max(ga, gb)
    sa, sb = s[c.sl[a]], s[c.sl[b]]
    plain = sa.max() + sb.max()
    far = c.sl[b] if gb > ga else c.sl[a]
    between = np.arange(jl, jh)  # joint indices jl..jh-1 = joints jl+1..jh
    rel = np.sqrt(2 * np.sum(reach[far][:, between] ** 2 / kp[between], axis=1)).max()
    D = dist0[(a, b)]
    lim = lambda slope: ((max(D - CLEAR, 0)) / slope) ** 2
    rows.append((a, b, plain, rel, D, lim(plain), lim(rel)))
rows.sort(key=lambda r: r[5])
print(f"{'pair':34s} s_a+s_b  relative [m/sqrt(J)]  D(start) [cm]  E limit plain / relative [J] (clearance 1 cm)")
for a, b, plain, rel, D, lp, lr in rows[:30]:
    print(f"{a[6:]+'-'+b.replace('panda_',''):34s} {plain:7.3f}  {rel:7.3f}   {D*100:7.1f}   {lp:8.3f} / {lr:8.3f}")
