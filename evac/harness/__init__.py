"""The test harness: replayed clients, rendered footage and crowds, the sample map, the demo, screenshots."""
