# Figure "R" pose mission of Appendix A.6 (Section 5.2), for `tricopter-gcs mission upload`.
#
# frame ENU: x east, y north, z up [m] in the vehicle's local frame, whose origin is the ground point of
# the global origin (home). z = 0.0965 is the CM height standing on the landing gear: the first waypoint
# is the vehicle on the ground at the mission's start (t = 0), so arm on the ground at home and start.
# t [s] counts from the mission's start. yaw, pitch, roll [deg] are A.6's h = [yaw, pitch, roll]: ZYX
# Euler angles of body FRD in local NED, unwrapped (the vehicle turns the way the numbers go: yaw 0,
# -180, ..., -540). Uploaded as MAV_CMD_WAYPOINT_USER_1 items in MAV_FRAME_LOCAL_NED; the vehicle
# stops at each waypoint (zero rates), as A.6.
frame: ENU
waypoints:
  - {t: 0,  x: 0, y: 0, z: 0.0965, yaw: 0,    pitch: 0,   roll: 0}
  - {t: 10, x: 1, y: 1, z: 2,      yaw: -180, pitch: -64, roll: 0}
  - {t: 20, x: 2, y: 2, z: 2,      yaw: -270, pitch: -64, roll: 0}
  - {t: 30, x: 3, y: 1, z: 2,      yaw: -360, pitch: -64, roll: 0}
  - {t: 40, x: 2, y: 0, z: 2,      yaw: -450, pitch: -64, roll: 0}
  - {t: 50, x: 1, y: 1, z: 2,      yaw: -540, pitch: -64, roll: 0}
  - {t: 60, x: 0, y: 1, z: 2,      yaw: -540, pitch: -45, roll: 0}
