from setuptools import find_packages, setup

package_name = "afford_nodes"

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
    description="The decentralized robot node: teammate model from topics, affordance, policy, command; live policy swap.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["robot_node = afford_nodes.robot_node:main"]},
)
