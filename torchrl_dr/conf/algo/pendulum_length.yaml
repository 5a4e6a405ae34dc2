# Best hyperparameters of the paper's Table 3 (top): Pendulum, length perturbation.
defaults:
  - base_algo

mvr_rfqi: {data: model, robust: true, steps: 5000, batch_size: 100, rho: 0.3, divergence: tv, k_samples: 0, epsilon: 0.5}
mvr_fqi: {data: model, robust: false, steps: 2000, batch_size: 100, epsilon: 0.5}
rfqi: {data: simulator, robust: true, steps: 2000, batch_size: 100, rho: 0.9, divergence: tv, k_samples: 0, epsilon: 0.5}
fqi: {data: simulator, robust: false, steps: 5000, batch_size: 500, epsilon: 0.5}
gamma: 0.99
