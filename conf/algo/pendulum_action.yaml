# Best hyperparameters of the paper's Table 3 (bottom): Pendulum, action perturbation.
defaults:
  - base_algo

mvr_rfqi: {data: model, robust: true, steps: 20000, batch_size: 100, rho: 0.5, divergence: tv, k_samples: 0, epsilon: 0.3}
mvr_fqi: {data: model, robust: false, steps: 50000, batch_size: 100, epsilon: 0.3}
rfqi: {data: simulator, robust: true, steps: 50000, batch_size: 100, rho: 0.1, divergence: tv, k_samples: 0, epsilon: 0.5}
fqi: {data: simulator, robust: false, steps: 5000, batch_size: 500, epsilon: 0.5}
gamma: 0.99
# Robust planning on the learned model (beyond the paper): 31x31 grid value, 11 torques, greedy
# robust lookahead; K-sample KL at rho = 0.1 (MVR+RFVI) and the nominal target (MVR+FVI).
mvr_rfvi: {robust: true, target: ksample, divergence: kl, rho: 0.1, gamma: 0.98, value: grid, grid_points: [31], iterations: 80, states_per_iteration: 1000, num_actions: 11, route: greedy}
mvr_fvi: {robust: false, gamma: 0.98, value: grid, grid_points: [31], iterations: 80, states_per_iteration: 1000, num_actions: 11, route: greedy}
