# Best hyperparameters of the paper's Table 4: Cartpole (force and gravity).
defaults:
  - base_algo

mvr_rfqi: {data: model, robust: true, steps: 5000, batch_size: 500, rho: 0.5, divergence: tv, k_samples: 0, epsilon: 0.3}
mvr_fqi: {data: model, robust: false, steps: 50000, batch_size: 100, epsilon: 0.3}
rfqi: {data: simulator, robust: true, steps: 5000, batch_size: 100, rho: 0.3, divergence: tv, k_samples: 0, epsilon: 0.3}
fqi: {data: simulator, robust: false, steps: 10000, batch_size: 100, epsilon: 0.3}
gamma: 0.99
# Robust planning on the learned model (beyond the paper): a 9x9x21x15 grid value fitted by robust
# FVI (K-sample KL, rho = 0.1; MVR+FVI: the nominal target), acting by CEM on the model (the MPC
# settings above: 30 candidates, horizon 15, 6 elites, 5 rounds) with the fitted V as terminal value
# (the one-step greedy lookahead cannot see through the swing-up).
mvr_rfvi: {robust: true, target: ksample, divergence: kl, rho: 0.1, gamma: 0.95, value: grid, grid_points: [9, 9, 21, 15], iterations: 60, states_per_iteration: 2000, num_actions: 11, route: cem, cem: {horizon: 15, num_candidates: 30, top_k: 6, iterations: 5}}
mvr_fvi: {robust: false, gamma: 0.95, value: grid, grid_points: [9, 9, 21, 15], iterations: 60, states_per_iteration: 2000, num_actions: 11, route: cem, cem: {horizon: 15, num_candidates: 30, top_k: 6, iterations: 5}}
