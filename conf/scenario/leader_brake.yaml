# The ego's leader eases off for a second, then brakes hard to a much lower speed; docs/scenarios.md.
_target_: controller.loop.scenarios.LeaderBrake
name: leader_brake
start_s: 8.0            # s after the policy takes over: the leader is chosen (SUMO's) or inserted
max_gap_m: 80.0         # m: SUMO's leader of the ego within this bumper-to-bumper gap is the one that brakes
insert_gap_m: 40.0      # m: else a car is inserted with this gap ahead of the ego, at the ego's speed
length: 5.0             # m, an inserted leader
follow_s: 6.0           # s of ordinary driving before it eases off
ease_decel_mps2: 0.5    # m/s^2 while it eases off
ease_s: 1.0             # s it eases off ("for about a second")
brake_decel_mps2: 4.0   # m/s^2 of the hard brake
brake_to_mps: 8.0       # m/s it brakes to
hold_s: 4.0             # s it stays at that speed before its car following takes over again
retry_s: 2.0            # s: insertion retried each step this long while SUMO finds no room
