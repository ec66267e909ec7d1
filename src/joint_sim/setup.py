from setuptools import find_packages, setup

package_name = "joint_sim"

setup(
    name=package_name,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="hilc maintainers",
    maintainer_email="maintainers@hilc.invalid",
    description="Nonlinear elastic-joint simulator with quantized encoders (library, ROS 2 node).",
    license="Apache-2.0",
    python_requires=">=3.11",
    entry_points={
        "console_scripts": [
            "joint_sim = joint_sim.node:main",
        ],
    },
)
