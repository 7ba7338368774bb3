# Default campaign spec (tricopter campaign SCENARIO --runs N --out DIR; --vary FILE for another).
#
# The paper's Section 5.1.5 errors of the stack's estimates relative to the plant's truth
# (hat = (1 + e) truth): b_T -10 %, b_m -32 %, m0 -10 %, m +3.4 %, J +33 %. Each is drawn here
# uniformly within +-50 % of the paper's value, so the paper's case is the centre of the campaign
# and the envelope plots show the trend through it; paper.yaml holds them fixed (only the noise
# varies between runs). J0 (not in the paper) stays exact.
#
# A quantity is a number (fixed) or {dist: fixed, value: V} | {dist: uniform, low: A, high: B} |
# {dist: normal, mean: M, sd: S, low: A, high: B} (low/high optional: truncation) |
# {dist: loguniform, low: A, high: B} | {dist: choice, values: [...]}.
description: the paper's Section 5.1.5 parameter errors, each within +-50 % of the paper's value
paper_laws: false          # true: the paper's laws alone (no integral action)
gimbal: false              # true: the two-axis gimbal actuator option
errors:
  b_T: {dist: uniform, low: -0.15, high: -0.05}
  b_m: {dist: uniform, low: -0.48, high: -0.16}
  m0: {dist: uniform, low: -0.15, high: -0.05}
  m: {dist: uniform, low: 0.017, high: 0.051}
  J: {dist: uniform, low: 0.165, high: 0.495}
  J0: 0.0
wind:
  profile: default         # docs/architecture.md's gusts; none | still | constant:vx,vy,vz | default:SCALE | CSV path
  scale: 1.0               # multiplies the default profile
noise:
  seed: per-run            # each run's own sensor-noise seed; an integer fixes one noise draw for all runs
gains: {}                  # section.key of flightstack.control.gains.Gains -> value or distribution
