defaults:
  - base_env

name: cartpole
