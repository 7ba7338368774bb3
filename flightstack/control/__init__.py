"""Control laws of the holonomic tricopter (Section 4): pure, compiled computations.

- ``vectoring``: Eq. (28a), the per-TA vectoring controller, and Eq. (9a), the relative TA dynamics.
- ``allocation``: Eqs. (39)-(40) with (A16c), (A18), the minimum-norm thrust allocation.
- ``pose``: Eqs. (35)-(38) with (A12)-(A17), the body-0 pose tracking law.
- ``integral``: switchable integral action on e_x and e_R (beyond the paper).
- ``filters``: the q_d reference shaper (Section 5.1.2; the Butterworth low-pass is
  flightstack.butterworth).
- ``gains``: the rates and gains, each declared once (their parameters), and their dataclasses.
"""
