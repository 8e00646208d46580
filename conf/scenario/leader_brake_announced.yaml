# The ego's leader brakes hard after a gentle first stage a driver (or a predictor) can see coming: it eases
# off for three seconds before the brake, the way real slow-downs are announced; docs/scenarios.md.
# Reference: the brake onset (a reaction before it is anticipation); the event's onset: the easing off.
defaults:
  - leader_brake
  - _self_
name: leader_brake_announced
ease_decel_mps2: 1.0    # m/s^2 while it eases off: visible in its speed (3 m/s over ease_s)
ease_s: 3.0             # s it eases off before the hard brake
