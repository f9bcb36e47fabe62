// The client matrix's node-postgres program (bench/client_matrix.py runs it): each check named on the command
// line runs on a fresh pg.Client (which reads PGHOST, PGPORT, PGUSER, PGPASSWORD and PGDATABASE), and prints one
// JSON line with what it saw or the SQLSTATE it got. It judges nothing: the harness compares with known answers.
'use strict'

const { Readable, Writable } = require('node:stream')
const { pipeline } = require('node:stream/promises')
const pg = require('pg')
const copyStreams = require('pg-copy-streams')

const env = (name) => {
  const value = process.env[name]
  if (value === undefined) throw new Error(`${name} is not set`)
  return value
}

// query_timeout: a hung server fails the check, not the whole run.
const connect = async () => {
  const client = new pg.Client({ query_timeout: 35000, connectionTimeoutMillis: 10000 })
  client.on('error', () => {}) // a connection the server drops is reported by the query that needed it
  await client.connect()
  return client
}

const row = async (client, sql) => {
  const result = await client.query({ text: sql, rowMode: 'array' })
  return result.rows[0].map(String)
}

const column = async (client, sql) => (await client.query({ text: sql, rowMode: 'array' })).rows.map((r) => r[0])

const checks = {
  connect: (client) => row(client, env('MATRIX_CHECK_SQL')),

  metadata: async (client) => ({
    tables: await column(client, env('MATRIX_TABLES_SQL')),
    columns: await column(client, env('MATRIX_COLUMNS_SQL')),
    pk: await column(client, env('MATRIX_PK_SQL')),
  }),

  // A named query is parsed once per connection and executed from then on (extended protocol).
  prepared_join: async (client) => {
    const out = []
    for (const params of env('MATRIX_JOIN_PARAMS').split(';')) {
      const values = params.split('|')
      const result = await client.query({ name: 'matrix_join', text: env('MATRIX_JOIN_SQL'), values, rowMode: 'array' })
      out.push(result.rows[0].map(String))
    }
    return out
  },

  copy_out: async (client) => {
    const sql = `COPY (${env('MATRIX_COPY_OUT_QUERY')}) TO STDOUT WITH (FORMAT csv)`
    const chunks = []
    const sink = new Writable({
      write(chunk, _encoding, done) {
        chunks.push(chunk)
        done()
      },
    })
    await pipeline(client.query(copyStreams.to(sql)), sink)
    return Buffer.concat(chunks).toString('utf8')
  },

  copy_in: async (client) => {
    for (const sql of env('MATRIX_COPY_SETUP').split('\n')) await client.query(sql)
    const sql = `COPY ${env('MATRIX_COPY_TABLE')} FROM STDIN WITH (FORMAT csv)`
    await pipeline(Readable.from([env('MATRIX_COPY_CSV')]), client.query(copyStreams.from(sql)))
    return row(client, env('MATRIX_COPY_CHECK'))
  },

  errors: async (client) => {
    const out = []
    for (const sql of env('MATRIX_ERRORS').split('\n')) {
      try {
        await client.query(sql)
        out.push('no error')
      } catch (err) {
        out.push(String(err.code))
      }
    }
    return out.concat(await row(client, env('MATRIX_CHECK_SQL')))
  },

  // pg.Client#cancel(client, query) opens the cancel connection and sends the session's CancelRequest.
  cancel: async (client) => {
    const out = []
    let query
    const running = new Promise((resolve, reject) => {
      query = new pg.Query(env('MATRIX_LONG_SQL'), [], (err, result) => (err ? reject(err) : resolve(result)))
    })
    client.query(query) // a Query with a callback: query_timeout wraps the callback, not the events
    const timer = setTimeout(() => new pg.Client().cancel(client, query), 500)
    try {
      await running
      out.push('not cancelled')
    } catch (err) {
      out.push(String(err.code))
    }
    clearTimeout(timer)
    return out.concat(await row(client, env('MATRIX_CHECK_SQL')))
  },

  abandon: async (client) => {
    const running = client.query(env('MATRIX_LONG_SQL'))
    emit('abandon', 'value', 'started') // the harness kills this process now
    await running
    return 'finished'
  },
}

const emit = (check, key, value) => process.stdout.write(JSON.stringify({ check, [key]: value }) + '\n')

const main = async () => {
  for (const check of process.argv.slice(2)) {
    let client
    try {
      if (!(check in checks)) throw new Error(`unknown check ${check}`)
      client = await connect()
      emit(check, 'value', await checks[check](client))
    } catch (err) {
      emit(check, 'error', err.code ? `${err.code}: ${err.message}` : String(err))
    } finally {
      if (client) await client.end().catch(() => {})
    }
  }
}

main()
