# rl_zoo3 hyperparameters of dzarm/DeadZoneArmTrack-v0: the settings of sweeps/benchmark-td3.toml
# (tuned within an equal budget, docs/tuning.md). With rl_zoo3 installed
# (pip install "deadzone-arm[zoo]"):
#   python -m rl_zoo3.train --algo td3 --env dzarm/DeadZoneArmTrack-v0 --gym-packages dzarm.envs \
#       -conf hyperparams/td3.yml
# rl_zoo3 steps 16 single envs in a DummyVecEnv, much slower than `dzarm train`'s native vector
# env (README, "Pure RL on the Track task"); the budget is the manifest's.
dzarm/DeadZoneArmTrack-v0:
  n_envs: 16
  n_timesteps: !!float 6e5
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3
  gamma: 0.99
  batch_size: 256
  buffer_size: 300000
  learning_starts: 1000
  train_freq: 1
  gradient_steps: 1
  tau: 0.005
  noise_type: 'normal'
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[64, 64])"
