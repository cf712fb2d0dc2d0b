"""Congestion-aware routing: grid graph, exact planners, cost-to-go field, routes, workers, benchmark."""

from evac.routing.field import CostField, compute_field, exit_fields
from evac.routing.grid import GridGraph, build_graph
from evac.routing.hysteresis import ExitHysteresis, sticky_plans
from evac.routing.planners import Algorithm, Planner
from evac.routing.plans import Plans, plans_from_field
from evac.routing.resolution import PeopleGrid, people_grid
from evac.routing.route import Route, RoutingError, route_of, start_nodes

__all__ = ["Algorithm", "CostField", "ExitHysteresis", "GridGraph", "PeopleGrid", "Planner", "Plans", "Route",
           "RoutingError", "build_graph", "compute_field", "exit_fields", "people_grid", "plans_from_field",
           "route_of", "start_nodes", "sticky_plans"]
