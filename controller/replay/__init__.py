"""The closed loop in recorded traffic (``traffic=replay``, docs/replay.md): the ego takes over one vehicle
of a highD or NGSIM recording whose other vehicles are placed in SUMO at every 0.1 s frame.

- :mod:`~controller.replay.log`: the recording's tracks and lanes in the project's frame;
- :mod:`~controller.replay.takeover`: which vehicle the ego replaces, and when;
- :mod:`~controller.replay.traffic`: the log in SUMO (``moveToXY`` each frame), the reactive hand-over;
- :mod:`~controller.replay.human`: the ``human`` policy, the recorded vehicle as recorded;
- :mod:`~controller.replay.attribution`: whose collision it was, the ego's or the log's.
"""
