# Best hyperparameters of the paper's Table 4: Cartpole (force and gravity).
defaults:
  - base_algo

mvr_rfqi: {data: model, robust: true, steps: 5000, batch_size: 500, rho: 0.5, divergence: tv, k_samples: 0, epsilon: 0.3}
mvr_fqi: {data: model, robust: false, steps: 50000, batch_size: 100, epsilon: 0.3}
rfqi: {data: simulator, robust: true, steps: 5000, batch_size: 100, rho: 0.3, divergence: tv, k_samples: 0, epsilon: 0.3}
fqi: {data: simulator, robust: false, steps: 10000, batch_size: 100, epsilon: 0.3}
gamma: 0.99
# Robust planning on the learned model (beyond the paper), the route the report recommends for
# Cartpole: robust SAC on f_hat (the actor-critic route), 4 x 10^4 lean updates, with the history
# input (the last action and state change); MVR+RFVI trains on episodes of actuator gains drawn
# from [0, 2] (the gain set at rho = 1, domain randomisation over it), MVR+FVI on nominal episodes
# with K = 4 next-state atoms. The grid value and CEM settings are those of the former default
# route (a 9x9x21x15 grid value fitted by FVI, acting by CEM on the model with V as terminal value;
# experiments/launch.py FORMER_PLANNER_ROUTES, the rows tagged [cem]) and stay in the keys.
mvr_rfvi: {robust: true, target: gain, divergence: kl, rho: 1.0, gamma: 0.95, value: grid, grid_points: [9, 9, 21, 15], iterations: 60, states_per_iteration: 2000, num_actions: 11, route: actor_critic, cem: {horizon: 15, num_candidates: 30, top_k: 6, iterations: 5}, actor_critic: {updates: 40000, update_impl: lean, history: true, gain_randomization: true}}
mvr_fvi: {robust: false, gamma: 0.95, value: grid, grid_points: [9, 9, 21, 15], iterations: 60, states_per_iteration: 2000, num_actions: 11, num_samples: 4, route: actor_critic, cem: {horizon: 15, num_candidates: 30, top_k: 6, iterations: 5}, actor_critic: {updates: 40000, update_impl: lean, history: true}}
