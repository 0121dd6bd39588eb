# RL Baselines3 Zoo hyperparameters: PPO with snnpc's SNNPolicy on QuadrotorObstacle-v0.
#   python -m rl_zoo3.train --algo ppo --env QuadrotorObstacle-v0 --gym-packages quadrotor_gym \
#       -conf examples/zoo/ppo.yml -f runs/zoo
# (docs/packages.md has the whole recipe: enjoy, record_video, and the EM-trained start.)
QuadrotorObstacle-v0:
  policy: 'snn_policy.SNNPolicy'
  policy_kwargs: "dict(hidden_sizes=(20, 15), stochastic_sizes=(2, 0), activation='sigmoid', output_std='learned')"
  n_envs: 4
  n_timesteps: !!float 2e4
  n_steps: 512
  batch_size: 256
  learning_rate: !!float 3e-4
  gamma: 0.99
