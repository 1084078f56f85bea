"""The robot model: the project's OpenArm v10 right-arm description, its Pinocchio dynamics, and an
emulated arm (plant + operator hand) for running without hardware.

    from hw_core.robot.model import RobotModel            # g(q), dynamics, limits, kinematics
    from hw_core.robot.description import Mount, build_urdf
    from hw_core.robot.plant import PinocchioArmPlant, OperatorHand, ContactWall

Pure: Pinocchio and NumPy only (no zenoh, no python-can). Joint order everywhere: JOINT_NAMES
(joint1..joint7, gripper). Nothing is imported here, so `hw_core.robot.description` loads
without Pinocchio (the CLI builds its parsers fast).
"""
