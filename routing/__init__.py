"""Congestion-aware routing: grid graph, exact planners, cost-to-go field, routes, workers, benchmark."""

from routing.field import CostField, compute_field, exit_fields
from routing.grid import GridGraph, build_graph
from routing.hysteresis import ExitHysteresis, sticky_plans
from routing.planners import Algorithm, Planner
from routing.plans import Plans, plans_from_field
from routing.route import Route, RoutingError, route_of, start_nodes

__all__ = ["Algorithm", "CostField", "ExitHysteresis", "GridGraph", "Planner", "Plans", "Route",
           "RoutingError", "build_graph", "compute_field", "exit_fields", "plans_from_field", "route_of",
           "start_nodes", "sticky_plans"]
