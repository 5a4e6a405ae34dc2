# Figure 1 (c) and appendix: Reacher arm-joint stiffness 0 to 100 (absolute; nominal 0) with the
# spring reference position ("springref", MuJoCo qpos_spring) at 50 or 100.
defaults:
  - base_eval

episodes: 20
perturbations:
  stiffness_springref50:
    knob: stiffness0,stiffness1
    mode: absolute
    values: [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0]
    fixed: {springref0: 50.0, springref1: 50.0}
  stiffness_springref100:
    knob: stiffness0,stiffness1
    mode: absolute
    values: [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0]
    fixed: {springref0: 100.0, springref1: 100.0}
