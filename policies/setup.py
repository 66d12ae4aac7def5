from setuptools import find_packages, setup

package_name = "policies"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="afford maintainers",
    maintainer_email="maintainers@example.com",
    description="How a robot decides, without ROS: Algorithm 1 affordances, heuristics, and the Policy interface.",
    license="Apache-2.0",
    entry_points={"console_scripts": []},
)
