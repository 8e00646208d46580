# Ego vehicle: dynamic bicycle model (paper, Dynamic Bicycle Model, Table II).
_target_: controller.mpc.vehicle.VehicleParams
m: 1470.0          # kg, Table II: mass of the vehicle
k_f: -100000.0     # N/rad, Table II: front axle equivalent sideslip stiffness (negative in the paper's sign convention)
k_r: -100000.0     # N/rad, Table II: rear axle equivalent sideslip stiffness
l_f: 1.085         # m, Table II: distance between C.m. and front axle
l_r: 2.503         # m, Table II: distance between C.m. and rear axle
I_z: 2400.0        # kg m^2, Table II: yaw inertia of vehicle body
b: ${decision.b}   # m, ego body length (paper, Lane-change Decision, Constraints: b = 5 m)
u_eps: 1.0         # m/s, project's choice: tyre slip angles divide by max(u, u_eps) (guards u ~ 0)
rk4_substeps: 2    # project's choice: RK4 sub-steps per closed-loop plant step (rk4_step), at least
rk4_max_h_lambda: 2.0  # project's choice: largest h |lambda| an RK4 step takes on the fastest lateral mode (RK4 is
                       # stable to 2.785): more plant sub-steps at low speed, the NMPC's slip speed floored
