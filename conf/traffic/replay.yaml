# @package _global_
# The ego in replayed real traffic (docs/replay.md): `python controller/evaluate.py traffic=replay
# source=highd raw_dir=DIR` (or source=ngsim). The recorded vehicles are placed in SUMO at every 0.1 s
# frame on a network of the recording's lanes, the ego takes over one recorded vehicle per episode.
# Episodes are take-overs, named <log>_v<vehicle id>_f<take-over frame> (+ "_s0": a replay has no seed).
traffic:
  kind: replay
  mode: non_reactive      # non_reactive: the log plays as recorded | reactive: the vehicles behind a departed ego are SUMO's (nuPlan's names)
  ego: auto               # a recorded vehicle's id (every log holding it), or auto: up to max_egos per log with enough road ahead
  max_egos: 4             # auto: take-overs per log, spread over the log's vehicles in order of entry
  take_over_s: 3.2        # s of the vehicle's log before the policy takes over: its 3.1 s of perception history + the step it enters
  min_drive_s: 8.0        # s: auto takes vehicles with at least this much log after the take-over (highD's ~420 m: ~12 s at 33 m/s)
  lane_window_s: 3.0      # s: a collision is the log's only if the ego kept one lane this long before it (controller/replay/attribution.py)
  departure_m: 0.5        # m: the ego this far from its logged position has departed from the log (reactive)
  reactive_behind_m: 100.0   # m behind the ego's front bumper: the vehicles handed to SUMO once it departed (reactive)
  road_margin_m: 200.0    # m of road before the recording's first rear bumper and after its last front bumper
  default_width_m: 1.8    # m: the width of NGSIM vehicles from the data portal's CSV (it has no v_Width)
  idm:                    # the vType of a vehicle handed to SUMO (reactive): SUMO's IDM at its own last logged speed
    carFollowModel: IDM
    accel: 2.6
    decel: 4.5
    tau: 1.0
    minGap: 2.5
flows: ${replay_take_overs:}   # the take-overs (read from raw_dir; controller/experiment/replay.py)
seeds: [0]
out_dir: results/replay_${oc.select:source.name,none}   # results/replay_highd, results/replay_ngsim
policies: [human, sumo, frozen_time, cslstm]
report:
  pairs: [[cslstm, human], [frozen_time, human], [sumo, human], [cslstm, frozen_time]]
