# Best hyperparameters of the paper's Table 5: Reacher (stiffness, springref 50 / 100).
defaults:
  - base_algo

mvr_rfqi: {data: model, robust: true, steps: 10000, batch_size: 500, rho: 0.5, divergence: tv, k_samples: 0, epsilon: 0.3}
mvr_fqi: {data: model, robust: false, steps: 20000, batch_size: 500, epsilon: 0.3}
rfqi: {data: simulator, robust: true, steps: 40000, batch_size: 500, rho: 0.1, divergence: tv, k_samples: 0, epsilon: 0.3}
fqi: {data: simulator, robust: false, steps: 20000, batch_size: 500, epsilon: 0.3}
gamma: 0.99
# Robust planning on the learned model (beyond the paper), the route the report recommends for
# Reacher: robust SAC on f_hat (the actor-critic route), 4 x 10^4 lean updates, with the history
# input (the last action and state change); MVR+RFVI trains on episodes of actuator gains drawn
# from [0, 2] (the gain set at rho = 1, domain randomisation over it), MVR+FVI on nominal episodes.
# The MLP value settings (angles as cos / sin, states of S mixed half-and-half with states the
# policy visits, 7x7 torques, K = 4 atoms) are those of the former default, the greedy robust
# lookahead (experiments/launch.py FORMER_PLANNER_ROUTES, the rows tagged [greedy]), and stay in the keys.
mvr_rfvi: {robust: true, target: gain, divergence: kl, rho: 1.0, gamma: 0.95, value: mlp, mlp_hidden: [256, 256], mlp_epochs: 3, iterations: 40, states_per_iteration: 1000, num_actions: 7, num_samples: 4, policy_state_fraction: 0.5, policy_rollouts: 32, route: actor_critic, actor_critic: {updates: 40000, update_impl: lean, history: true, gain_randomization: true}}
mvr_fvi: {robust: false, gamma: 0.95, value: mlp, mlp_hidden: [256, 256], mlp_epochs: 3, iterations: 40, states_per_iteration: 1000, num_actions: 7, num_samples: 4, policy_state_fraction: 0.5, policy_rollouts: 32, route: actor_critic, actor_critic: {updates: 40000, update_impl: lean, history: true}}
