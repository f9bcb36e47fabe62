import java.io.StringReader;
import java.io.StringWriter;
import java.math.BigDecimal;
import java.sql.Connection;
import java.sql.DatabaseMetaData;
import java.sql.DriverManager;
import java.sql.PreparedStatement;
import java.sql.ResultSet;
import java.sql.SQLException;
import java.sql.Statement;
import java.util.ArrayList;
import java.util.Iterator;
import java.util.LinkedHashMap;
import java.util.List;
import java.util.Map;
import java.util.Properties;
import org.postgresql.PGConnection;

/**
 * The client matrix's pgjdbc program (bench/client_matrix.py compiles and runs it): each check named on the
 * command line runs on a fresh connection, the way an application uses pgjdbc, and prints one JSON line with
 * what it saw or the SQLSTATE it got. It judges nothing: the harness compares with the data's known answers.
 */
public class Matrix {
    static String env(String name) {
        String value = System.getenv(name);
        if (value == null) throw new IllegalStateException(name + " is not set");
        return value;
    }

    static Connection connect() throws SQLException {
        Properties props = new Properties();
        props.setProperty("user", env("PGUSER"));
        props.setProperty("password", env("PGPASSWORD"));
        props.setProperty("connectTimeout", "10");
        props.setProperty("socketTimeout", "35"); // a hung server fails the check, not the whole run
        String url = "jdbc:postgresql://" + env("PGHOST") + ":" + env("PGPORT") + "/" + env("PGDATABASE");
        return DriverManager.getConnection(url, props);
    }

    /** The one-row answer of `sql`, every column as text. */
    static List<String> row(Connection conn, String sql) throws SQLException {
        try (Statement st = conn.createStatement(); ResultSet rs = st.executeQuery(sql)) {
            rs.next();
            List<String> out = new ArrayList<>();
            for (int i = 1; i <= rs.getMetaData().getColumnCount(); i++) out.add(rs.getString(i));
            return out;
        }
    }

    static List<String> column(ResultSet rs, String name) throws SQLException {
        List<String> out = new ArrayList<>();
        try (rs) {
            while (rs.next()) out.add(rs.getString(name));
        }
        return out;
    }

    static Object run(String check) throws Exception {
        try (Connection conn = connect()) {
            switch (check) {
                case "connect":
                    return row(conn, env("MATRIX_CHECK_SQL"));
                case "metadata": {
                    DatabaseMetaData meta = conn.getMetaData();
                    Map<String, Object> out = new LinkedHashMap<>();
                    out.put("tables", column(meta.getTables(null, null, "%", new String[] {"TABLE"}), "TABLE_NAME"));
                    out.put("columns", column(meta.getColumns(null, null, "orders", "%"), "COLUMN_NAME"));
                    out.put("pk", column(meta.getPrimaryKeys(null, null, "orders"), "COLUMN_NAME"));
                    return out;
                }
                case "prepared_join": {
                    // Ten executions of one PreparedStatement: from the fifth on pgjdbc prepares it on the server
                    // (prepareThreshold) and asks for binary results.
                    List<Object> out = new ArrayList<>();
                    String sql = env("MATRIX_JOIN_SQL").replaceAll("\\$\\d+", "?");
                    try (PreparedStatement ps = conn.prepareStatement(sql)) {
                        for (String params : env("MATRIX_JOIN_PARAMS").split(";")) {
                            String[] p = params.split("\\|");
                            ps.setString(1, p[0]);
                            ps.setDate(2, java.sql.Date.valueOf(p[1]));
                            ps.setBigDecimal(3, new BigDecimal(p[2]));
                            try (ResultSet rs = ps.executeQuery()) {
                                rs.next();
                                out.add(List.of(rs.getString(1), String.valueOf(rs.getBigDecimal(2))));
                            }
                        }
                    }
                    return out;
                }
                case "copy_out": {
                    StringWriter out = new StringWriter();
                    String sql = "COPY (" + env("MATRIX_COPY_OUT_QUERY") + ") TO STDOUT WITH (FORMAT csv)";
                    conn.unwrap(PGConnection.class).getCopyAPI().copyOut(sql, out);
                    return out.toString();
                }
                case "copy_in": {
                    try (Statement st = conn.createStatement()) {
                        for (String sql : env("MATRIX_COPY_SETUP").split("\n")) st.execute(sql);
                    }
                    String sql = "COPY " + env("MATRIX_COPY_TABLE") + " FROM STDIN WITH (FORMAT csv)";
                    conn.unwrap(PGConnection.class).getCopyAPI().copyIn(sql, new StringReader(env("MATRIX_COPY_CSV")));
                    return row(conn, env("MATRIX_COPY_CHECK"));
                }
                case "cursor": {
                    // Outside autocommit with a fetch size, pgjdbc reads through a portal, a batch at a time.
                    conn.setAutoCommit(false);
                    long rows = 0, sum = 0;
                    try (Statement st = conn.createStatement()) {
                        st.setFetchSize(Integer.parseInt(env("MATRIX_CURSOR_FETCH")));
                        try (ResultSet rs = st.executeQuery(env("MATRIX_CURSOR_SQL"))) {
                            while (rs.next()) {
                                rows++;
                                sum += rs.getLong(1);
                            }
                        }
                    }
                    conn.commit();
                    return List.of(String.valueOf(rows), String.valueOf(sum));
                }
                case "errors": {
                    List<String> out = new ArrayList<>();
                    for (String sql : env("MATRIX_ERRORS").split("\n")) {
                        try (Statement st = conn.createStatement()) {
                            st.executeQuery(sql).close();
                            out.add("no error");
                        } catch (SQLException e) {
                            out.add(String.valueOf(e.getSQLState()));
                        }
                    }
                    out.addAll(row(conn, env("MATRIX_CHECK_SQL")));
                    return out;
                }
                case "cancel": {
                    List<String> out = new ArrayList<>();
                    try (Statement st = conn.createStatement()) {
                        Thread canceller = new Thread(() -> {
                            try {
                                Thread.sleep(500);
                                st.cancel();
                            } catch (Exception e) {
                                throw new RuntimeException(e);
                            }
                        });
                        canceller.start();
                        try {
                            st.executeQuery(env("MATRIX_LONG_SQL")).close();
                            out.add("not cancelled");
                        } catch (SQLException e) {
                            out.add(String.valueOf(e.getSQLState()));
                        }
                        canceller.join();
                    }
                    out.addAll(row(conn, env("MATRIX_CHECK_SQL")));
                    return out;
                }
                case "abandon": {
                    try (Statement st = conn.createStatement()) {
                        emit(check, "value", "started");
                        st.executeQuery(env("MATRIX_LONG_SQL")).close(); // the harness kills this process now
                    }
                    return "finished";
                }
                default:
                    throw new IllegalArgumentException("unknown check " + check);
            }
        }
    }

    static void emit(String check, String key, Object value) {
        System.out.println("{\"check\": " + json(check) + ", " + json(key) + ": " + json(value) + "}");
        System.out.flush();
    }

    static String json(Object value) {
        if (value == null) return "null";
        if (value instanceof List) {
            StringBuilder out = new StringBuilder("[");
            for (Iterator<?> it = ((List<?>) value).iterator(); it.hasNext(); ) {
                out.append(json(it.next())).append(it.hasNext() ? ", " : "");
            }
            return out.append("]").toString();
        }
        if (value instanceof Map) {
            StringBuilder out = new StringBuilder("{");
            for (Iterator<? extends Map.Entry<?, ?>> it = ((Map<?, ?>) value).entrySet().iterator(); it.hasNext(); ) {
                Map.Entry<?, ?> e = it.next();
                out.append(json(String.valueOf(e.getKey()))).append(": ").append(json(e.getValue()));
                out.append(it.hasNext() ? ", " : "");
            }
            return out.append("}").toString();
        }
        StringBuilder out = new StringBuilder("\"");
        for (char c : value.toString().toCharArray()) {
            if (c == '"' || c == '\\') out.append('\\').append(c);
            else if (c < 0x20) out.append(String.format("\\u%04x", (int) c));
            else out.append(c);
        }
        return out.append('"').toString();
    }

    public static void main(String[] args) {
        for (String check : args) {
            try {
                emit(check, "value", run(check));
            } catch (SQLException e) {
                emit(check, "error", e.getSQLState() + ": " + e.getMessage());
            } catch (Exception e) {
                emit(check, "error", e.toString());
            }
        }
    }
}
