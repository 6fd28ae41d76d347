std_msgs/Header header

geometry_msgs/Transform   task_frame
geometry_msgs/Pose        pose
geometry_msgs/Twist       twist
geometry_msgs/Wrench      wrench
crtk_msgs/SetpointMode[6] axis_mode
