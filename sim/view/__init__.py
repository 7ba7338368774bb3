"""The 3D view: the vehicle, its thrusting assemblies and their thrust in the browser (viser), live from
a SITL or a stack over zenoh (:mod:`.live`), or from a flight log with a time slider (:mod:`.replay`).

A ground tool: it only reads declared telemetry topics (or a ULog) and never publishes; the flight's
processes do not know it is there. :mod:`.pose` turns what arrives into one drawable sample per vehicle
(pure computation), :mod:`.scene` draws samples with viser, :mod:`.cli` is ``tricopter view``.
Frames are the paper's (docs/frames.md): inertial ENU (x east, y north, z up), body 0 RFU.
"""
