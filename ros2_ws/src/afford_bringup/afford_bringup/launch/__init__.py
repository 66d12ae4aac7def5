"""Running teams: team configs (team_config, team_policy; no ROS), child processes
(processes), the launcher of `afford team` (launcher) and live policy swaps (live)."""
