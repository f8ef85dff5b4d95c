"""Hardware drivers: ELMO SimplIQ drives (``drivers.elmo``) and the 6-DOF force sensor (``drivers.fsm``).

Nothing in this package imports the rest of the project; the simulator and the rig build on it.
"""
