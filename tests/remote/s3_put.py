"""Uploads a folder to an S3-compatible server: `s3_put.py ENDPOINT BUCKET PREFIX DIR`.

Creates the bucket when it is missing; every file of DIR goes to `PREFIX/<relative path>`.
Credentials come from the usual AWS_* environment (any key works against moto).
"""

import os
import sys

import boto3

endpoint, bucket, prefix, root = sys.argv[1:5]
s3 = boto3.client("s3", endpoint_url=endpoint, region_name=os.environ.get("AWS_DEFAULT_REGION", "us-east-1"))
if bucket not in [b["Name"] for b in s3.list_buckets().get("Buckets", [])]:
    s3.create_bucket(Bucket=bucket)
n = 0
for dirpath, _, files in os.walk(root):
    for name in sorted(files):
        path = os.path.join(dirpath, name)
        key = "/".join([prefix.strip("/"), os.path.relpath(path, root)]).lstrip("/")
        s3.upload_file(path, bucket, key)
        n += 1
print(n)
