"""One closed-loop episode: the ego in SUMO traffic, every 0.1 s perceive -> predict -> decide -> control.

- :mod:`~controller.loop.perception`: tracks and per-lane neighbours of the ego; :mod:`~controller.loop.scene`
  the perceived scene the predictors take;
- :mod:`~controller.loop.predictors`: frozen time and the CS-LSTM behind one interface;
- :mod:`~controller.loop.sumo_env`: the SUMO side (the recorder's highway and flows, the ego placed in it);
- :mod:`~controller.loop.driver`: the MPC driver (predictor, decision, NMPC, plant) stepped per perception;
- :mod:`~controller.loop.episode`: one policy's episode, its per-step trace and summary.
"""
