from setuptools import find_packages, setup

package_name = "hilc_ros"

setup(
    name=package_name,
    version="0.2.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        # The one parameter file of the project (config/ at the top of the repository).
        ("share/" + package_name + "/config", ["../../config/hilc.yaml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="hilc maintainers",
    maintainer_email="maintainers@hilc.invalid",
    description="What a robot runs with hilc: the protocol, the node framework, the 1 kHz "
    "controller, the per-trial recorder and the learner.",
    license="Apache-2.0",
    python_requires=">=3.11",
    entry_points={
        "console_scripts": [
            "controller = hilc_ros.controller:main",
            "recorder = hilc_ros.recorder:main",
            "learner = hilc_ros.learner:main",
        ],
    },
)
