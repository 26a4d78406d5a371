"""The payload service: config, loops, perching, failsafes, logging, CLI and demo.

The service (:class:`payload_app.runtime.PayloadService`) is a facade over parts with one job
each. Where a change goes:

- :mod:`payload_app.runtime` — start-up and shut-down order, the threads and their rule;
- :mod:`payload_app.startup` — what the servos, the bridge and its parameters, the estimator
  and the IMU source are built from, the arm brought to rest, the retry of a start-up step;
- :mod:`payload_app.run_logs` — which files a run writes (run record, tlog, sample CSV);
- :mod:`payload_app.loops` — how the IMU and supervisor loops wait, time their iterations and
  flush the logs;
- :mod:`payload_app.supervisor_tick` — what the supervisor does every control period, in order;
- :mod:`payload_app.mavlink_handler` — what each MAVLink callback (command, cancel, parameter,
  mission, link, attitude) hands to which part;
- :mod:`payload_app.commanding` — what a command does or why it is refused, a mission item's
  command, what a parameter change applies;
- :mod:`payload_app.motion_actions` — the perch sequence's arm moves, the compliant approach,
  the COMMAND_ACK progress of a running move or perch;
- :mod:`payload_app.supervision` — the failsafes' inputs and the arm action each takes, the
  thread rule's failsafe, the hold on GCS loss, what the log says about the autopilot link;
- :mod:`payload_app.force_estimate` — the force estimate of each IMU sample, the low-pass, the
  published estimate, the tare;
- :mod:`payload_app.vehicle_inputs` — the vehicle's attitude and acceleration as received;
- :mod:`payload_app.telemetry` — the published estimate, the telemetry snapshot, the health,
  the sample-log rows and their writer, the run summary's loop figures;
- :mod:`payload_app.service_readings` — what others read of the service (perch log, counts,
  health, the telemetry snapshot);
- :mod:`payload_app.shutdown` — how each part is put away on stop, in order;
- :mod:`payload_app.service_report` — the status for the live view and the run summary.

Around the service: :mod:`payload_app.config` (its sections, cross-key checks, parsing and
rendering in ``config_*``), :mod:`payload_app.flight_log` (``flight_log_*``: the report's
model, file choice, tlog scan), :mod:`payload_app.client` (``client_link``, ``client_params``)
over :mod:`payload_app.ground_protocol` (``ground_commands``, ``ground_telemetry``,
``ground_errors``); each of those modules' docstrings says what belongs where.

Parts and their owners (one owner per piece of state):

- servo bus + :class:`arm.controller.ArmController` — the controller's own thread at
  ``servos.control_rate_hz``; everyone else only calls its thread-safe command methods;
- IMU source, estimator, low-pass, contact flag, sample log — the **IMU loop** thread (one
  estimate per IMU sample, :mod:`payload_app.force_estimate`); it publishes the latest
  estimate under that part's lock;
- perch state machine, failsafe manager, mission follower, running command actions — the
  **supervisor loop** at the control rate; command handlers (bridge thread) touch them only
  under ``_lock``;
- the MAVLink link, heartbeat (1 Hz), telemetry streams, params — the
  :class:`mavlink_bridge.MavlinkBridge` I/O thread; ``telemetry_snapshot()`` reads published
  values only;
- between them only published values: the controller's immutable snapshot (read without its
  lock), the latest estimate (``ForceEstimation.latest``), the perch state the supervisor
  publishes (:attr:`~payload_app.motion_actions.MotionActions.perch_state`), and the IMU gaps
  the IMU loop notes for the supervisor (a :class:`~payload_app.loop_stats.GapLog`, which
  loses no update);
- the emulated world (servo emulator with the plant, IMU emulator, bar) when the drivers are
  ``emulated``.

Locks are plain (none is taken twice by one thread), taken in one order: the service's
``_lock``, then the arm controller's, then the servo bus's. Nothing the service calls under
``_lock`` calls back into it (the controller's listeners run after its lock is released, the
bridge's sends are posted to its thread).

"""
