# What sumo-gui shows with gui=true (controller/loop/gui.py; docs/evaluation.md, Watching an episode): its playback, the view
# that follows the ego, and the colours of what the controller predicted and planned. Display settings,
# not the paper's.
_target_: controller.loop.gui.GuiParams
_convert_: all
delay_ms: ${gui_delay_ms}       # ms of wall time per 0.1 s step once the policy drives (100: real time)
keep_open: ${gui_keep_open}     # sumo-gui stays open after the last policy
draw_modes: true         # the CS-LSTM's other maneuver modes, thinner (frozen time has one forecast)
window_size: [1280, 720]  # px, sumo-gui's window
view_width_m: 160.0      # m of road across the view, which follows the ego
label_ahead_m: 55.0      # m ahead of the ego where each lane's cost J is written
status_offset_m: 3.0     # m left of the road's left edge: the status line
label_size_px: 50.0
forecast_width_m: 0.35   # line widths (m, in the scene)
mode_width_m: 0.12
plan_width_m: 0.5
ego_color: [230, 30, 30, 255]        # RGBA
predicted_color: [0, 170, 255, 255]  # predicted vehicles (the neighbour lanes' followers) and their forecasts
leader_color: [255, 140, 0, 255]     # the leaders in the left, own and right lane and their forecasts
mode_alpha: 110
plan_color: [40, 220, 60, 255]       # the ego's NMPC plan
lane_color: [40, 220, 60, 70]        # the chosen lane, shaded ahead of the ego
label_color: [255, 255, 255, 255]
