"""``python -m flightstack.msg``: print the message reference (Markdown)."""

from flightstack.msg import schema_markdown

print(schema_markdown())
