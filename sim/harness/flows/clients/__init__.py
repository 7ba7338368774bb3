"""Ground-station clients of the flows, each run in its own process (``python -m``) as a user runs
MAVSDK: they print one ``RESULT{json}`` line. Times they report are on the vehicle's clock (ODOMETRY's
time stamp), so a loaded machine's slower lockstep changes only the wall time."""
