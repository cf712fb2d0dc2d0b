"""Device clients of the evacuation server: typed answers, an asyncio client and a blocking one."""

from evac.client.answers import Alignment, Answer, Dropped, PoseEstimate, Refused, Reply, Route, Throttled
from evac.client.client import AsyncClient, ClientConfig, ClientError, Stream, StreamCounts
from evac.client.messages import frame_message, pose_message
from evac.client.sync import Client, SyncStream

__all__ = ["Alignment", "Answer", "AsyncClient", "Client", "ClientConfig", "ClientError", "Dropped", "PoseEstimate",
           "Refused", "Reply", "Route", "Stream", "StreamCounts", "SyncStream", "Throttled",
           "frame_message", "pose_message"]
