from sb3_grcpo import videos  # with MUJOCO_GL=egl set on a machine without a display

cell = "benchmarks/results/evaluation/cells/source/HopperTilt-v4/ppo/seed0/"
model = videos.load_policy("ppo", cell + "model.zip")
clips = [
    videos.policy_frames(env, model, cell + "vecnormalize.pkl", n_steps=60, width=160, height=200)
    for env in ("HopperTilt-v4", "HopperLongLeg-v4")
]
videos.write_clip("hopper_stock_vs_longleg.gif", videos.side_by_side(clips), fps=20)
