# The authors' released evaluation of Reacher (rsshyam/MVR-RFQI, RFQI/eval_rfqi_springref_check.py,
# perturbed_env/bacreacher_perturbed.py, run with --springref=100): reset(springref=s,
# joint_stiffness_x=x) sets the spring reference qpos_spring = s on both joints and the stiffness
# x on ONE joint, the other staying at 0. Joint 0: x = 0, 2.5, ..., 97.5; joint 1: x = 0, 5, ..., 95
# (the released grids, not coarsened). Both sweeps at springref 100 (the released script) and 50
# (the value the paper's appendix names). The start is Reacher's own reset. 20 episodes.
defaults:
  - base_eval

episodes: 20
protocol: released_code
perturbations:
  joint0_stiffness_springref100:
    knob: stiffness0
    mode: absolute
    values: [0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0, 22.5, 25.0, 27.5, 30.0, 32.5, 35.0, 37.5, 40.0, 42.5, 45.0, 47.5, 50.0, 52.5, 55.0, 57.5, 60.0, 62.5, 65.0, 67.5, 70.0, 72.5, 75.0, 77.5, 80.0, 82.5, 85.0, 87.5, 90.0, 92.5, 95.0, 97.5]
    fixed: {springref0: 100.0, springref1: 100.0, stiffness1: 0.0}
  joint1_stiffness_springref100:
    knob: stiffness1
    mode: absolute
    values: [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0, 60.0, 65.0, 70.0, 75.0, 80.0, 85.0, 90.0, 95.0]
    fixed: {springref0: 100.0, springref1: 100.0, stiffness0: 0.0}
  joint0_stiffness_springref50:
    knob: stiffness0
    mode: absolute
    values: [0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0, 22.5, 25.0, 27.5, 30.0, 32.5, 35.0, 37.5, 40.0, 42.5, 45.0, 47.5, 50.0, 52.5, 55.0, 57.5, 60.0, 62.5, 65.0, 67.5, 70.0, 72.5, 75.0, 77.5, 80.0, 82.5, 85.0, 87.5, 90.0, 92.5, 95.0, 97.5]
    fixed: {springref0: 50.0, springref1: 50.0, stiffness1: 0.0}
  joint1_stiffness_springref50:
    knob: stiffness1
    mode: absolute
    values: [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0, 60.0, 65.0, 70.0, 75.0, 80.0, 85.0, 90.0, 95.0]
    fixed: {springref0: 50.0, springref1: 50.0, stiffness0: 0.0}
