"""The world that runs a flight stack inside it (as Gazebo launches PX4): benchmarks, in-process
scenarios, the SITL launcher and campaigns. The only place besides the ``tricopter`` console
script that imports both ``flightstack`` and ``sim``."""
