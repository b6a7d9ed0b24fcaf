"""What the installation puts in the environment."""

from importlib import metadata


def test_one_opencv_distribution_provides_cv2():
    # opencv-python, -headless, -contrib-python ... all install the same cv2 package over each other
    names = sorted({d.metadata["Name"].lower() for d in metadata.distributions() if d.metadata["Name"]
                    and d.metadata["Name"].lower().startswith("opencv")})
    assert len(names) == 1, f"several OpenCV distributions share cv2: {names}"


def test_the_test_extra_leaves_ray_out():
    requirements = metadata.requires("motsfusion-jax") or []
    test = [r for r in requirements if 'extra == "test"' in r]
    assert test and not any(r.lower().startswith("ray") for r in test)
