# The cloud-shaped local stack: an S3 + SQS endpoint (moto server: bucket notifications reach
# the queue as on AWS), a worker that polls the queue and runs the handler, and the leaderboard.
# Ports are published on 127.0.0.1 only. `docker-compose up --build`, then open
# http://127.0.0.1:8000/. Steps and the AWS equivalent: docs/pipeline.md and docs/aws.md.

x-wavebench-env: &wavebench-env
  WAVEBENCH_STORE: s3
  WAVEBENCH_BUCKET: wavebench
  WAVEBENCH_S3_ENDPOINT_URL: http://aws:5000
  WAVEBENCH_QUEUE_URL: http://aws:5000/000000000000/wavebench-runs
  WAVEBENCH_REGION: us-east-1
  WAVEBENCH_DATA_DIR: /data
  AWS_ACCESS_KEY_ID: local
  AWS_SECRET_ACCESS_KEY: local
  AWS_DEFAULT_REGION: us-east-1

services:
  aws:
    build:
      context: .
      target: local-aws
    image: wavebench:local-aws
    # moto keeps S3 and SQS in one process, which is what lets S3 notify the queue.
    command: ["moto_server", "-H", "0.0.0.0", "-p", "5000"]
    ports:
      - "127.0.0.1:5000:5000"
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:5000/moto-api/', timeout=3)"]
      interval: 5s
      timeout: 5s
      retries: 12

  worker:
    build:
      context: .
      target: runtime
    image: wavebench:local
    # --provision creates the bucket, the queue with its dead-letter queue and the notification.
    command: ["wavebench", "worker", "--provision"]
    environment: *wavebench-env
    volumes:
      - worker-data:/data
    depends_on:
      aws:
        condition: service_healthy
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "-c", "from wavebench.pipeline.settings import load_settings; from wavebench.pipeline.factories import sqs_client; s = load_settings(); sqs_client(s).get_queue_attributes(QueueUrl=s.queue_url, AttributeNames=['QueueArn'])"]
      interval: 10s
      timeout: 10s
      retries: 6
      start_period: 20s

  web:
    build:
      context: .
      target: runtime
    image: wavebench:local
    # The worker consumes the queue; the web app only submits and reads.
    command: ["wavebench", "serve", "--host", "0.0.0.0", "--port", "8000", "--data", "/data", "--no-consumer"]
    environment: *wavebench-env
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - web-data:/data
    depends_on:
      aws:
        condition: service_healthy
      worker:
        condition: service_started
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 20s

volumes:
  worker-data:
  web-data:
