# robot_localization parameters for the simulated robot (fusion-replay simulate localization):
# the wheels' forward speed and turn rate, the IMU's yaw, turn rate and forward acceleration.
# Same keys and layout as a ROS2 ekf_node file; `fusion-replay localize` and the
# ekf_localization / ukf_localization modules read it as it is.
ukf_filter_node:
  ros__parameters:
    frequency: 50.0
    sensor_timeout: 0.1
    two_d_mode: true
    map_frame: map
    odom_frame: odom
    base_link_frame: base_link
    world_frame: odom
    odom0: /odom
    odom0_config: [false, false, false,
                   false, false, false,
                   true,  true,  false,
                   false, false, true,
                   false, false, false]
    imu0: /imu/data
    imu0_config: [false, false, false,
                  false, false, true,
                  false, false, false,
                  false, false, true,
                  true,  false, false]
    imu0_remove_gravitational_acceleration: true
    filter_type: ukf
    alpha: 0.001
    kappa: 0.0
    beta: 2.0
