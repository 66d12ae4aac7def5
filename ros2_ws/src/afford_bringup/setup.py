from setuptools import find_packages, setup

package_name = "afford_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={"afford_bringup": ["launch/fastdds.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="afford maintainers",
    maintainer_email="maintainers@example.com",
    description="The afford command line, team launcher, team configs and ROS benchmarks.",
    license="Apache-2.0",
    # `afford` goes on PATH (no setup.cfg script_dir override): it is a user command.
    entry_points={"console_scripts": ["afford = afford_bringup.cli:main"]},
)
