"""The simulated rover, camera, room and operator that stand in for the hardware.

Public API of the world (docs/simulator.md explains every constant):

- ``roverd.sim.track``: ``Track.load(path)`` / ``Track.from_data(dict, source)`` /
  ``builtin_track("training" | "testing")`` -> ``Track`` (pydantic; bad files raise
  ``TrackError`` naming the file and the field). ``Pose(x, y, heading)``. A track has
  ``corners`` (``Corner.number`` 1..N, where the centreline turns), ``stretches``
  (stretch k leads into corner k in point order), ``length``, ``direction_for(clockwise)``
  (+1 point order / -1 against), ``nearest(x, y)``, ``lateral_offset(x, y, direction)``,
  ``progress(x, y, direction)``, ``on_track(x, y)`` (rover centre on the felt band),
  ``point_at(s, direction)``, ``stretch_after(corner, direction)``,
  ``pose_on_stretch(k, direction, fraction=0.5)``, ``heading_error(pose, direction)``.
- ``roverd.sim.world``: ``World(track, config=None, seed=None)``: top-down raster of
  the felt on a tiled floor under fluorescent light, plus the wall panorama.
- ``roverd.sim.render``: ``Renderer(world, config=None)``;
  ``.render(pose, rng, yaw_rate=0.0)`` -> BGR uint8 480 x 640 x 3 with the nuisances of
  the config; ``.render_clean(pose)`` without them; ``.project(pose, x, y, z=0)`` -> pixel
  or None; ``.reset()``; ``CameraModel`` (its benchmark is ``roverd.bench.render``).
- ``roverd.sim.rover``: ``SimRover(pose, RoverParams, rng)`` or
  ``rover_from_config(pose, sim_config, rng)``; ``.apply(left, right, dt)`` with wheel
  commands -255..255; ``.step(command)`` one thesis-style drive step; ``.place(pose)``;
  ``.pose``, ``.speed``, ``.yaw_rate`` (pass it to ``render`` for motion blur).
- ``roverd.sim.teacher``: ``Teacher(sim_config)``; ``.decide(track, pose, direction, rng)``;
  ``.demonstrate(world, rover, renderer, rng, max_steps=None)`` -> iterator of
  ``(frame, Command)`` (the rover is stepped after each yield);
  ``collect_road_samples(...)``, ``collect_training_cases(...)`` and ``teach(...)`` fill a
  ``RoadLibrary`` (30 samples) and ``TrainingCases`` (`per_command` of each).
- ``roverd.sim.devices``: ``SimBody``, ``SimCamera`` and ``SimMotorLink`` implement the
  ``Camera`` and ``MotorLink`` Protocols of ``roverd.ports`` for ``roverd run --sim``;
  ``ScaledClock`` runs simulated time faster than the wall; ``SimCamera(on_demand=True)``
  renders only the frames whose image is read.
- ``roverd.sim.person``: ``Person(sim_config, body, camera, commands, seed)``, the operator
  as a phone client of the daemon's remote hub (a ``RemoteChannel``) with a reaction time
  (``reaction_time(rng, mean_s)``) and look-aways (``Attention``); ``.demonstrate(...)``,
  ``.coach_pass(...)`` and ``.test_lap(...)`` are awaited on the daemon's event loop.
"""
