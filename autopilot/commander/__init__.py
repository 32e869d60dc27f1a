"""The commander (PX4's commander): arming, the landed state, mode changes and failsafe decisions.

- ``commander``: the ``Commander``, which owns the vehicle's status and carries out the commands,
  with the mode table (``MODE_TABLE``) that says how each mode is entered.
- ``modes``: the flight modes and what a mode needs (``ModeSpec``).
- ``status``: the vehicle status the commander writes and the navigator reads.
- ``command_result``: a command's MAV_RESULT and message.
- ``arming``: the pre-arm checks and the auto-disarm rules.
- ``landed``: the landed-state detector.
- ``flight_clock``: flight time counted from the last arming, in exact microseconds.
- ``failsafe``: the ``Failsafe`` interface, its actions, the registry and today's failsafes
  (position loss, offboard loss). New failsafes implement ``Failsafe`` and are registered with
  ``Commander.failsafes.add``.
- ``link_loss``: the data-link-loss failsafe (NAV_DLL_ACT after COM_DL_LOSS_T without a ground
  station's HEARTBEAT), registered and fed by the application.
- ``geofence_failsafe``: the geofence failsafe (GF_ACTION, GF_PREDICT: brake short of the fence,
  then act) and the mission's fence check.
- ``saturation``: the rotor-saturation monitor behind "Rotors saturated".

Package imports are explicit (``from autopilot.commander.modes import FlightMode``): the modules
the navigator and the events need are leaves, and importing them does not import the commander.
"""
