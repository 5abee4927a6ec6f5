"""The run's record: MCAP topics and schemas, the writer, and the reader with recovery."""
