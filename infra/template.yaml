AWSTemplateFormatVersion: "2010-09-09"
Transform: AWS::Serverless-2016-10-31
Description: >-
  wavebench run-processing pipeline: uploads to the bucket's raw/ prefix notify an SQS queue, a
  Lambda function (wavebench.pipeline.aws_lambda.handler) fed by the queue validates, converts and scores each
  run, and Glue tables over the results let Athena query across all runs. Deploy steps: docs/aws.md.

Parameters:
  BucketName:
    Type: String
    Description: Name of the runs bucket (globally unique).
    AllowedPattern: "^[a-z0-9][a-z0-9-]{1,61}[a-z0-9]$"
  GlueDatabaseName:
    Type: String
    Default: wavebench
    AllowedPattern: "^[a-z0-9_]{1,255}$"
  MaxReceiveCount:
    Type: Number
    Default: 5
    MinValue: 1
    MaxValue: 1000
    Description: Deliveries of a message before it moves to the dead-letter queue.

Globals:
  Function:
    Runtime: python3.11
    Architectures: [x86_64]

Resources:
  RunsDeadLetterQueue:
    Type: AWS::SQS::Queue
    Properties:
      MessageRetentionPeriod: 1209600  # 14 days to look at what failed
      SqsManagedSseEnabled: true

  RunsQueue:
    Type: AWS::SQS::Queue
    Properties:
      # Six times the function timeout, as AWS advises for queues feeding Lambda, so a
      # message is not shown again while a run is still being processed.
      VisibilityTimeout: 5400
      MessageRetentionPeriod: 1209600
      SqsManagedSseEnabled: true
      RedrivePolicy:
        deadLetterTargetArn: {"Fn::GetAtt": [RunsDeadLetterQueue, Arn]}
        maxReceiveCount: {Ref: MaxReceiveCount}

  RunsQueuePolicy:
    Type: AWS::SQS::QueuePolicy
    Properties:
      Queues: [{Ref: RunsQueue}]
      PolicyDocument:
        Version: "2012-10-17"
        Statement:
          - Sid: BucketSendsObjectCreated
            Effect: Allow
            Principal: {Service: s3.amazonaws.com}
            Action: sqs:SendMessage
            Resource: {"Fn::GetAtt": [RunsQueue, Arn]}
            Condition:
              ArnLike: {"aws:SourceArn": {"Fn::Sub": "arn:${AWS::Partition}:s3:::${BucketName}"}}
              StringEquals: {"aws:SourceAccount": {Ref: "AWS::AccountId"}}

  RunsBucket:
    Type: AWS::S3::Bucket
    DependsOn: RunsQueuePolicy  # S3 checks it may send to the queue when the notification is set
    DeletionPolicy: Retain
    UpdateReplacePolicy: Retain
    Properties:
      BucketName: {Ref: BucketName}
      BucketEncryption:
        ServerSideEncryptionConfiguration:
          - ServerSideEncryptionByDefault: {SSEAlgorithm: AES256}
      PublicAccessBlockConfiguration:
        BlockPublicAcls: true
        BlockPublicPolicy: true
        IgnorePublicAcls: true
        RestrictPublicBuckets: true
      NotificationConfiguration:
        QueueConfigurations:
          - Event: "s3:ObjectCreated:*"
            Queue: {"Fn::GetAtt": [RunsQueue, Arn]}
            Filter:
              S3Key:
                Rules:
                  - {Name: prefix, Value: raw/}

  ProcessRunLogGroup:
    Type: AWS::Logs::LogGroup
    Properties:
      LogGroupName: {"Fn::Sub": "/aws/lambda/${AWS::StackName}-process-run"}
      RetentionInDays: 30

  # An explicit role instead of SAM's policy templates: the SQS event source would otherwise
  # attach a managed policy allowing every queue. This one names the bucket's prefixes, the one
  # queue and the one log group.
  ProcessRunRole:
    Type: AWS::IAM::Role
    Properties:
      AssumeRolePolicyDocument:
        Version: "2012-10-17"
        Statement:
          - Effect: Allow
            Principal: {Service: lambda.amazonaws.com}
            Action: sts:AssumeRole
      Policies:
        - PolicyName: process-run
          PolicyDocument:
            Version: "2012-10-17"
            Statement:
              - Sid: ReadRawUploads
                Effect: Allow
                Action: s3:GetObject
                Resource: {"Fn::Sub": "arn:${AWS::Partition}:s3:::${BucketName}/raw/*"}
              - Sid: WriteResultsAndState
                Effect: Allow
                # DeleteObject: a run deleted while it was processed has the handler remove what it wrote
                Action: [s3:GetObject, s3:PutObject, s3:DeleteObject]
                Resource:
                  - {"Fn::Sub": "arn:${AWS::Partition}:s3:::${BucketName}/results/*"}
                  - {"Fn::Sub": "arn:${AWS::Partition}:s3:::${BucketName}/status/*"}
                  - {"Fn::Sub": "arn:${AWS::Partition}:s3:::${BucketName}/baselines/*"}
                  # re-processing jobs: the handler records each run's outcome under its job
                  - {"Fn::Sub": "arn:${AWS::Partition}:s3:::${BucketName}/jobs/*"}
                  # tombstones of deleted runs (deleted/run=<id>.json), checked before each write
                  - {"Fn::Sub": "arn:${AWS::Partition}:s3:::${BucketName}/deleted/*"}
              - Sid: ListRunPrefixes
                Effect: Allow
                Action: s3:ListBucket
                Resource: {"Fn::Sub": "arn:${AWS::Partition}:s3:::${BucketName}"}
                Condition:
                  StringLike: {"s3:prefix": ["raw/*", "results/*", "status/*", "baselines/*", "jobs/*", "deleted/*"]}
              - Sid: ConsumeRunsQueue
                Effect: Allow
                # SendMessage: the pipeline queues its own low-priority jobs (re-simulation,
                # background re-processing) on the same queue (wavebench.pipeline.jobs).
                Action: [sqs:ReceiveMessage, sqs:DeleteMessage, sqs:GetQueueAttributes, sqs:ChangeMessageVisibility,
                         sqs:SendMessage]
                Resource: {"Fn::GetAtt": [RunsQueue, Arn]}
              - Sid: WriteOwnLogs
                Effect: Allow
                Action: [logs:CreateLogStream, logs:PutLogEvents]
                Resource: {"Fn::GetAtt": [ProcessRunLogGroup, Arn]}

  ProcessRunFunction:
    Type: AWS::Serverless::Function
    DependsOn: ProcessRunLogGroup
    Properties:
      FunctionName: {"Fn::Sub": "${AWS::StackName}-process-run"}
      Description: Validate, convert and score one uploaded run (wavebench.pipeline.aws_lambda.handler).
      CodeUri: ..
      Handler: wavebench.pipeline.aws_lambda.handler
      Role: {"Fn::GetAtt": [ProcessRunRole, Arn]}
      MemorySize: 3008
      Timeout: 900
      EphemeralStorage: {Size: 10240}  # raw, converted and result files of a large run in /tmp
      Environment:
        Variables:
          WAVEBENCH_STORE: s3
          WAVEBENCH_BUCKET: {Ref: BucketName}
          WAVEBENCH_QUEUE_URL: {Ref: RunsQueue}
          WAVEBENCH_REGION: {Ref: "AWS::Region"}
          WAVEBENCH_DATA_DIR: /tmp/wavebench
          WAVEBENCH_MAX_RECEIVES: {Ref: MaxReceiveCount}
          WAVEBENCH_STORE_TRAJECTORIES: "true"  # Athena's trajectories table reads them
      Events:
        RunsQueueMessages:
          Type: SQS
          Properties:
            Queue: {"Fn::GetAtt": [RunsQueue, Arn]}
            BatchSize: 1
            FunctionResponseTypes: [ReportBatchItemFailures]

  GlueDatabase:
    Type: AWS::Glue::Database
    Properties:
      CatalogId: {Ref: "AWS::AccountId"}
      DatabaseInput:
        Name: {Ref: GlueDatabaseName}
        Description: wavebench runs (docs/pipeline.md, key layout)

  TrajectoriesTable:
    Type: AWS::Glue::Table
    Properties:
      CatalogId: {Ref: "AWS::AccountId"}
      DatabaseName: {Ref: GlueDatabase}
      TableInput:
        Name: trajectories
        Description: Every sample of every run with its energy under fleet-mix-v1 (wavebench.pipeline.trajectories).
        TableType: EXTERNAL_TABLE
        Parameters: {classification: parquet, EXTERNAL: "TRUE"}
        PartitionKeys: &partitions
          - {Name: scenario, Type: string}
          - {Name: run, Type: string}
          - {Name: energy, Type: string}
          - {Name: query, Type: string}
        StorageDescriptor:
          Location: {"Fn::Sub": "s3://${BucketName}/results/trajectories/"}
          InputFormat: org.apache.hadoop.hive.ql.io.parquet.MapredParquetInputFormat
          OutputFormat: org.apache.hadoop.hive.ql.io.parquet.MapredParquetOutputFormat
          SerdeInfo:
            SerializationLibrary: org.apache.hadoop.hive.ql.io.parquet.serde.ParquetHiveSerDe
          Columns:
            - {Name: time_step, Type: double}
            - {Name: id, Type: string}
            - {Name: x, Type: double}
            - {Name: y, Type: double}
            - {Name: speed, Type: double}
            - {Name: headway, Type: double}
            - {Name: leader_id, Type: string}
            - {Name: follower_id, Type: string}
            - {Name: leader_rel_speed, Type: double}
            - {Name: target_accel_with_noise_with_failsafe, Type: double}
            - {Name: target_accel_no_noise_no_failsafe, Type: double}
            - {Name: target_accel_with_noise_no_failsafe, Type: double}
            - {Name: target_accel_no_noise_with_failsafe, Type: double}
            - {Name: realized_accel, Type: double}
            - {Name: road_grade, Type: double}
            - {Name: edge_id, Type: string}
            - {Name: lane_id, Type: int}
            - {Name: distance, Type: double}
            - {Name: relative_position, Type: double}
            - {Name: vehicle_type, Type: string}
            - {Name: source_id, Type: string}
            - {Name: run_id, Type: string}
            - {Name: distribution_id, Type: string}
            - {Name: model_id, Type: string}
            - {Name: fuel_rate_gps, Type: double}
            - {Name: power_w, Type: double}
            - {Name: infeasible, Type: boolean}

  RunKpisTable:
    Type: AWS::Glue::Table
    Properties:
      CatalogId: {Ref: "AWS::AccountId"}
      DatabaseName: {Ref: GlueDatabase}
      TableInput:
        Name: run_kpis
        Description: One row per run and vehicle distribution with the run's KPIs (columns as in wavebench.pipeline.kpi_columns).
        TableType: EXTERNAL_TABLE
        Parameters: {classification: parquet, EXTERNAL: "TRUE"}
        PartitionKeys: *partitions
        StorageDescriptor:
          Location: {"Fn::Sub": "s3://${BucketName}/results/run_kpis/"}
          InputFormat: org.apache.hadoop.hive.ql.io.parquet.MapredParquetInputFormat
          OutputFormat: org.apache.hadoop.hive.ql.io.parquet.MapredParquetOutputFormat
          SerdeInfo:
            SerializationLibrary: org.apache.hadoop.hive.ql.io.parquet.serde.ParquetHiveSerDe
          Columns:
            - {Name: run_id, Type: string}
            - {Name: scenario_id, Type: string}
            - {Name: distribution_id, Type: string}
            - {Name: entry_id, Type: string}
            - {Name: controller, Type: string}
            - {Name: seed, Type: bigint}
            - {Name: is_baseline, Type: boolean}
            - {Name: engine, Type: string}
            - {Name: submitter, Type: string}
            - {Name: penetration, Type: double}
            - {Name: measured_penetration, Type: double}
            - {Name: fuel_economy_mpg, Type: double}
            - {Name: throughput_veh_per_hour, Type: double}
            - {Name: avg_speed_m_per_s, Type: double}
            - {Name: lane_changes_per_100_veh, Type: double}
            - {Name: safety_rate_pct, Type: double}
            - {Name: submitted_at, Type: string}
            - {Name: local_fuel_economy_mpg, Type: double}
            - {Name: local_vehicles_counted, Type: bigint}
            - {Name: percent_infeasible, Type: double}
            - {Name: vehicles_entered, Type: bigint}
            - {Name: distance_weighted_speed_m_per_s, Type: double}
            - {Name: vmt_miles, Type: double}
            - {Name: worst_safety_value_m, Type: double}
            - {Name: vehicles_counted, Type: bigint}
            - {Name: cavs_counted, Type: bigint}
            - {Name: energy_version, Type: string}
            - {Name: query_version, Type: string}

Outputs:
  BucketName:
    Value: {Ref: RunsBucket}
  QueueUrl:
    Value: {Ref: RunsQueue}
  DeadLetterQueueUrl:
    Value: {Ref: RunsDeadLetterQueue}
  FunctionName:
    Value: {Ref: ProcessRunFunction}
  GlueDatabase:
    Value: {Ref: GlueDatabase}
