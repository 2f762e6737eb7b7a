"""Cameras and robots beyond the simulator's own loop, and the live runner that servoes with them
(``fusionservo live``): a :class:`~fusionservo.live.camera.Camera` gives frames, a
:class:`~fusionservo.live.robot.Robot` takes camera twists; the simulated UR5 / free camera
(:mod:`.sim`), OpenCV cameras (:mod:`.camera`) and a UR arm over ``ur_rtde`` (:mod:`.ur`)
implement them, and :func:`fusionservo.live.runner.run_live` closes the loop at a fixed rate."""
