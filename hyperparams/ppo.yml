# rl_zoo3 hyperparameters of dzarm/DeadZoneArmTrack-v0: the settings of sweeps/benchmark-ppo.toml
# (tuned within an equal budget, docs/tuning.md), and of the residual task below. With rl_zoo3 installed
# (pip install "deadzone-arm[zoo]"):
#   python -m rl_zoo3.train --algo ppo --env dzarm/DeadZoneArmTrack-v0 --gym-packages dzarm.envs \
#       -conf hyperparams/ppo.yml
# rl_zoo3 steps 16 single envs in a DummyVecEnv, much slower than `dzarm train`'s native vector
# env (README, "Pure RL on the Track task"); the budget is the manifest's.
dzarm/DeadZoneArmTrack-v0:
  n_envs: 16
  n_timesteps: !!float 3e6
  policy: 'MlpPolicy'
  n_steps: 256
  batch_size: 1024
  n_epochs: 5
  gamma: 0.99
  learning_rate: !!float 1e-3
  policy_kwargs: "dict(log_std_init=-2.0, net_arch=[64, 64])"

# Residual PPO on hinf-proj (the env's defaults: base hinf-proj, hold 20, alpha (4, 1) N m,
# scenario randomized): the settings of sweeps/benchmark-residual.toml.
#   python -m rl_zoo3.train --algo ppo --env dzarm/ResidualDeadZoneArm-v1 \
#       --gym-packages dzarm.train -conf hyperparams/ppo.yml
dzarm/ResidualDeadZoneArm-v1:
  n_envs: 16
  n_timesteps: !!float 2.5e6
  policy: 'MlpPolicy'
  n_steps: 256
  batch_size: 1024
  n_epochs: 5
  gamma: 0.98
  learning_rate: !!float 3e-4
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=[64, 64])"
