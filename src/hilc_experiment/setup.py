from setuptools import find_packages, setup

package_name = "hilc_experiment"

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
    description="hilc experiment tooling: trial orchestration, the paper's experiment and its "
    "report, bag replay through the learner, the benchmark harness.",
    license="Apache-2.0",
    python_requires=">=3.11",
    entry_points={
        "console_scripts": [
            "run_trials = hilc_experiment.orchestrate:main",
            "experiment = hilc_experiment.experiment:main",
            "learner_replay = hilc_experiment.replay:main",
        ],
    },
)
