defaults:
  - base_env

name: reacher
