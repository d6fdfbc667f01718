from sb3_grcpo import sources, videos  # with MUJOCO_GL=egl set on a machine without a display

source = sources.path("HopperTilt-v4")  # the PPO source that ships with the package
model = videos.load_policy("ppo", source / "model.zip")
clips = [
    videos.policy_frames(env, model, source / "vecnormalize.pkl", n_steps=60, width=160, height=200)
    for env in ("HopperTilt-v4", "HopperLongLeg-v4")
]
videos.write_clip("hopper_stock_vs_longleg.gif", videos.side_by_side(clips), fps=20)
