"""Five-minute tour: load the reference machine, IK, EMJM, exact pose error, sensitivity."""
import numpy as np

import pkmerror as pe

m = pe.load_model("pkmt5")                                  # built-in model file
X = np.array([50, -40, -780, np.radians(8), np.radians(35)])  # x, y, z (mm), alpha, beta (rad)
print("actuators (mm):", pe.inverse_kinematics(m, X))
J = pe.emjm(m, X)                                           # (6, 51) error mapping Jacobian
g = {"L2.rail.ry": np.radians(0.1)}                          # one error: 0.1 deg tilt of rail 2
print("linear pose error:", J @ m.error_vector(g))
print("exact pose error: ", pe.pose_error(m, X, g))

s = pe.sensitivity(m, method="variance", n_samples=256)     # xarray.Dataset, dim "error"
print(s["rank_score"].to_series().sort_values(ascending=False).head(10))
