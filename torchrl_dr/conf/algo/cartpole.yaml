# Best hyperparameters of the paper's Table 4: Cartpole (force and gravity).
defaults:
  - base_algo

mvr_rfqi: {data: model, robust: true, steps: 5000, batch_size: 500, rho: 0.5, divergence: tv, k_samples: 0, epsilon: 0.3}
mvr_fqi: {data: model, robust: false, steps: 50000, batch_size: 100, epsilon: 0.3}
rfqi: {data: simulator, robust: true, steps: 5000, batch_size: 100, rho: 0.3, divergence: tv, k_samples: 0, epsilon: 0.3}
fqi: {data: simulator, robust: false, steps: 10000, batch_size: 100, epsilon: 0.3}
gamma: 0.99
