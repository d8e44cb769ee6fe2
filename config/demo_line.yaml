# rail_localization per-line parameters, written by `simulate` (seed 2013).
# initial_track_distance: the simulated start on this track model (m).
# regenerate: python -m rail_localization.nodes.simulate --regenerate-config config
/**:
  ros__parameters:
    track_file: demo_line_track.yaml
    wheel_radius: 0.1
    ticks_per_revolution: 16000
    encoder_input: joint_state
    left_wheel_joint: front_left_wheel_joint
    right_wheel_joint: front_right_wheel_joint
    wheelbase: 1.0
    initial_track_distance: 20.071178
    frame_id: earth
    child_frame_id: base_link
