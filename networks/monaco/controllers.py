"""Writes Monaco's controllers.csv from the authors' environment definition and the network.

usage: python3 controllers.py real_net_env.py most.net.xml > controllers.csv

The environment file defines NODES = {id: (phase_key, [neighbours])} and PHASES = {key: [states]};
both are read as Python literals (nothing in the file is executed). Incoming lanes are the lanes
of each signal's connections in link-index order, each listed once, as SUMO reports them.
"""
import ast
import sys
import xml.etree.ElementTree as ET


def literal(tree, name):
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == name for t in node.targets):
            return ast.literal_eval(node.value)
    sys.exit(f"{sys.argv[1]}: no {name} = ... assignment")


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    tree = ast.parse(open(sys.argv[1], encoding="utf-8").read())
    nodes, phases = literal(tree, "NODES"), literal(tree, "PHASES")
    links = {}
    for c in ET.parse(sys.argv[2]).getroot().iter("connection"):
        if c.get("tl") is not None and not c.get("from", "").startswith(":"):
            links.setdefault(c.get("tl"), []).append((int(c.get("linkIndex")), f"{c.get('from')}_{c.get('fromLane')}"))
    print("controller,phase_key,n_actions,phases,neighbors,incoming_lanes")
    for node in sorted(nodes):
        key, neighbours = nodes[node]
        lanes = []
        for _, lane in sorted(links.get(node, [])):
            if lane not in lanes:
                lanes.append(lane)
        states = phases[key]
        print(f"{node},{key},{len(states)},{' '.join(states)},{' '.join(neighbours)},{' '.join(lanes)}")


main()
