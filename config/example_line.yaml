# A complete per-line params file (launch-free) for your own line: copy it with your
# track file, and change what your trolley differs in. A relative track_file is looked up
# beside this file first, then in the working directory, then in share/rail_localization/config.
/**:
  ros__parameters:
    track_file: example_line_track.yaml   # WGS84 lon/lat/ellipsoidal h (EPSG:4979)
    wheel_radius: 0.1                     # m, front-left wheel (calibrate: see README)
    ticks_per_revolution: 16000           # only used with encoder_input: ticks
    encoder_input: joint_state            # joint_state (sensor_msgs/JointState) | ticks (std_msgs/Int32)
    left_wheel_joint: front_left_wheel_joint
    right_wheel_joint: front_right_wheel_joint
    wheelbase: 1.0                        # m, front-left to rear-left wheel
    # initial_track_distance: 20.0        # m; find it with `track-info TRACK --lla LAT LON H`,
    #                                     # or leave it out to start from the first `fix` / `initialpose`
    frame_id: earth                       # REP 105 ECEF frame
    child_frame_id: base_link
