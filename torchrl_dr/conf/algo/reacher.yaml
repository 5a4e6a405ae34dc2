# Best hyperparameters of the paper's Table 5: Reacher (stiffness, springref 50 / 100).
defaults:
  - base_algo

mvr_rfqi: {data: model, robust: true, steps: 10000, batch_size: 500, rho: 0.5, divergence: tv, k_samples: 0, epsilon: 0.3}
mvr_fqi: {data: model, robust: false, steps: 20000, batch_size: 500, epsilon: 0.3}
rfqi: {data: simulator, robust: true, steps: 40000, batch_size: 500, rho: 0.1, divergence: tv, k_samples: 0, epsilon: 0.3}
fqi: {data: simulator, robust: false, steps: 20000, batch_size: 500, epsilon: 0.3}
gamma: 0.99
