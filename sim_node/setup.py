from setuptools import find_packages, setup

package_name = "sim_node"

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
    description="Simulator of the affordance MRTA worlds: scenarios, batched continuous world, Algorithm 2 rewards, and the rclpy simulator node.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["sim_node = sim_node.sim_node:main"]},
)
