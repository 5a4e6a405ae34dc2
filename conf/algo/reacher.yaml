# Best hyperparameters of the paper's Table 5: Reacher (stiffness, springref 50 / 100).
defaults:
  - base_algo

mvr_rfqi: {data: model, robust: true, steps: 10000, batch_size: 500, rho: 0.5, divergence: tv, k_samples: 0, epsilon: 0.3}
mvr_fqi: {data: model, robust: false, steps: 20000, batch_size: 500, epsilon: 0.3}
rfqi: {data: simulator, robust: true, steps: 40000, batch_size: 500, rho: 0.1, divergence: tv, k_samples: 0, epsilon: 0.3}
fqi: {data: simulator, robust: false, steps: 20000, batch_size: 500, epsilon: 0.3}
gamma: 0.99
# Robust planning on the learned model (beyond the paper): an MLP value (angles as cos / sin) over
# physically consistent states of S mixed half-and-half with states the current policy visits on the
# model, 7x7 torques, K = 4 atoms, greedy robust lookahead; K-sample KL at rho = 0.1 (MVR+RFVI) and
# the nominal target (MVR+FVI).
mvr_rfvi: {robust: true, target: ksample, divergence: kl, rho: 0.1, gamma: 0.95, value: mlp, mlp_hidden: [256, 256], mlp_epochs: 3, iterations: 40, states_per_iteration: 1000, num_actions: 7, num_samples: 4, policy_state_fraction: 0.5, policy_rollouts: 32, route: greedy}
mvr_fvi: {robust: false, gamma: 0.95, value: mlp, mlp_hidden: [256, 256], mlp_epochs: 3, iterations: 40, states_per_iteration: 1000, num_actions: 7, num_samples: 4, policy_state_fraction: 0.5, policy_rollouts: 32, route: greedy}
