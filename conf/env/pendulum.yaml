defaults:
  - base_env

name: pendulum
