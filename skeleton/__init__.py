"""Kinematics: motion-capture file I/O (ASF/AMC, BVH, Kinect CSV), forward kinematics, elbow angles."""
