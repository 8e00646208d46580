# SUMO's run options, the same for the recording and the closed-loop evaluation.
_target_: datagen.scenario.SumoOptions
step_length: 0.1          # s, T_s (paper, Lane-change Decision, Modelling): one SUMO step is one frame, 10 Hz
lanechange_duration: 3.0  # s: SUMO moves lane changes laterally over 3 s instead of jumping (project's choice)
extra_args: []
