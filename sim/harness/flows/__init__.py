"""The PX4 user flows (takeoff and land, offboard steps, missions started on the ground, goto, RTL,
DO_REPOSITION, link and offboard loss) flown by real clients (MAVSDK, pymavlink) against the
two-process SITL, measured on the flight's ULog and checked against the flow targets."""
